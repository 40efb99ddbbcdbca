//! The touch panel end to end: the real `feedstation` binary on its simulated plant with the
//! panel on port 0, driven over HTTP and from Debian's chromium through chromedriver
//! (packages `chromium` and `chromium-driver`, which `.ci/run` installs; the browser test
//! fails, it does not skip, when they are missing).

use fantoccini::actions::{
    InputSource, MOUSE_BUTTON_LEFT, MouseActions, PointerAction, TouchActions,
};
use fantoccini::{Client, Locator};
use plc::events::{Alarm, EventKind};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The browser tests and the benchmark run one at a time: two chromiums and a benchmark
/// at once on a 2-core machine would starve the page's 150 ms jog renewals, which is not
/// what the tests are about.
static HEAVY: Mutex<()> = Mutex::new(());

fn heavy() -> std::sync::MutexGuard<'static, ()> {
    HEAVY.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs a browser test's body on its own runtime while holding [`HEAVY`].
fn one_at_a_time(body: impl std::future::Future<Output = ()>) {
    let _one = heavy();
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
        .block_on(body);
}

/// A running station with its panel, and everything it logged so far.
struct Station {
    child: Child,
    url: String,
    log: Arc<Mutex<Vec<String>>>,
    _state: tempfile::TempDir,
}

impl Station {
    /// Starts `feedstation run` with `args` and waits for the panel's address in its log.
    fn start(args: &[&str], state: tempfile::TempDir) -> Station {
        Station::start_on("127.0.0.1:0", args, state)
    }

    /// The same with the panel on `addr`.
    fn start_on(addr: &str, args: &[&str], state: tempfile::TempDir) -> Station {
        Station::spawn(addr, args, state)
    }

    fn spawn(addr: &str, args: &[&str], state: tempfile::TempDir) -> Station {
        let mut child = Command::new(env!("CARGO_BIN_EXE_feedstation"))
            .args(["run", "--hmi", addr, "--duration", "120"])
            .args(args)
            .env("FEEDSTATION_STATE_DIR", state.path())
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let (url_tx, url_rx) = std::sync::mpsc::channel();
        let lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let sink = log.clone();
        std::thread::spawn(move || {
            for line in lines.map_while(Result::ok) {
                if let Some(rest) = line.split("url=").nth(1)
                    && line.contains("hmi listening")
                {
                    let _ = url_tx.send(rest.trim().trim_end_matches('/').to_string());
                }
                sink.lock().unwrap().push(line);
            }
        });
        let url = url_rx
            .recv_timeout(Duration::from_secs(30))
            .unwrap_or_else(|_| panic!("no panel address logged: {:?}", log.lock().unwrap()));
        Station {
            child,
            url,
            log,
            _state: state,
        }
    }

    fn status(&self) -> Value {
        get_json(&format!("{}/api/status", self.url))
    }

    fn command(&self, c: Value) {
        assert_eq!(post_command(&self.url, &c, None), 202, "{c}");
    }

    /// Waits up to `secs` for `cond` on the status.
    fn wait_status(&self, secs: f64, what: &str, cond: impl Fn(&Value) -> bool) -> Value {
        let end = Instant::now() + Duration::from_secs_f64(secs);
        loop {
            let s = self.status();
            if cond(&s) {
                return s;
            }
            assert!(Instant::now() < end, "{what}: never; last status {s}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sends signal `sig` (`STOP`, `CONT`, ...) to the station's process.
    fn signal(&self, sig: &str) {
        let st = Command::new("kill")
            .args([&format!("-{sig}"), &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success(), "kill -{sig}");
    }

    /// SIGTERM, then the exit status and what it printed.
    fn stop(mut self) -> (bool, String) {
        let st = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
        let status = self.child.wait().unwrap();
        let mut out = String::new();
        std::io::Read::read_to_string(self.child.stdout.as_mut().unwrap(), &mut out).unwrap();
        (status.success(), out)
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// POSTs command `c` to the panel at `url` (with an `Authorization` header if given);
/// the HTTP status.
fn post_command(url: &str, c: &Value, auth: Option<&str>) -> u16 {
    let mut r = agent().post(&format!("{url}/api/command"));
    if let Some(a) = auth {
        r = r.header("Authorization", a);
    }
    r.send_json(c).unwrap().status().as_u16()
}

/// The JSON answer of a GET.
fn get_json(url: &str) -> Value {
    let mut r = agent().get(url).call().unwrap();
    r.body_mut().read_json().unwrap()
}

/// [`get_json`] from async code (the client blocks).
async fn get_json_async(url: String) -> Value {
    tokio::task::spawn_blocking(move || get_json(&url))
        .await
        .unwrap()
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(10)))
        .build()
        .into()
}

fn counter(s: &Value, name: &str) -> u64 {
    s["counters"][name].as_u64().unwrap()
}

#[test]
fn pausing_from_the_panel_holds_feeds_back_and_resuming_lets_them_go() {
    // The embedded simulated station: the first animal arrives 2 s after the start.
    let st = Station::start(&[], tempfile::tempdir().unwrap());
    st.command(json!({"command": "inhibit", "on": true}));
    let s = st.wait_status(5.0, "paused", |s| s["inhibited"] == true);
    assert_eq!(
        counter(&s, "feeds_started"),
        0,
        "a feed started before the pause reached the scan"
    );
    // Animals come and go (every 5 s on average, 6 s at the trough): none is fed.
    std::thread::sleep(Duration::from_secs(10));
    let s = st.status();
    assert_eq!(counter(&s, "feeds_started"), 0, "fed while paused: {s}");
    let log = st.log.lock().unwrap().join("\n");
    assert!(!log.contains("feed start"), "{log}");
    st.command(json!({"command": "inhibit", "on": false}));
    st.wait_status(30.0, "a feed after resuming", |s| {
        s["inhibited"] == false && counter(s, "feeds_completed") >= 1
    });
    // Today's intake on the panel comes from the SQLite ledger: the fed animal has its feed.
    let mut r = agent()
        .get(&format!("{}/api/intake", st.url))
        .call()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let v: Value = r.body_mut().read_json().unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert!(rows.len() >= 3, "one row per animal of the roster: {v}");
    let fed: Vec<&Value> = rows
        .iter()
        .filter(|r| r["feeds"].as_u64() > Some(0))
        .collect();
    assert!(!fed.is_empty(), "{v}");
    for r in fed {
        assert!(r["fed_g"].as_f64().unwrap() > 100.0, "{r}");
        assert!(r["allowance_g"].as_f64().unwrap() > 0.0, "{r}");
    }
    let url = st.url.clone();
    let (ok, out) = st.stop();
    assert!(ok && out.contains("final state off"), "{out}");
    // The panel goes with the station.
    assert!(agent().get(&format!("{url}/api/status")).call().is_err());
}

#[test]
fn a_client_that_holds_its_connection_does_not_keep_the_station_up() {
    let st = Station::start(&[], tempfile::tempdir().unwrap());
    st.wait_status(10.0, "idle", |s| s["state"] == "idle");
    // Half a request, never finished: a panel that hangs mid-request.
    let addr = st.url.trim_start_matches("http://").to_string();
    let mut stuck = std::net::TcpStream::connect(&addr).unwrap();
    std::io::Write::write_all(&mut stuck, b"GET /api/status HTTP/1.1\r\nHost: panel\r\n").unwrap();
    let t0 = Instant::now();
    let (ok, out) = st.stop();
    let took = t0.elapsed();
    assert!(ok && out.contains("final state off"), "{out}");
    // The orderly stop of an idle station plus at most the panel's 1 s.
    assert!(took < Duration::from_secs(5), "exit took {took:?}");
    drop(stuck);
}

#[test]
fn a_panel_address_that_cannot_be_served_stops_the_start() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["run", "--duration", "5", "--hmi", &addr])
        .env("FEEDSTATION_STATE_DIR", dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("hmi: listening on {addr}")), "{err}");
    // Refused before anything ran: no ledger was opened.
    assert!(!dir.path().join("ledger.db").exists());
}

/// `feedstation check` on the simulated default with `[hmi]` given as `section` (in
/// `dir/panel.toml`): the file's last line (the section's last key), success, stderr.
fn check_panel_section(dir: &std::path::Path, section: &str) -> (usize, bool, String) {
    let path = dir.join("panel.toml");
    let text = format!("{}\n[hmi]\n{section}", include_str!("../config/sim.toml"));
    std::fs::write(&path, &text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["check", "--config", path.to_str().unwrap()])
        .output()
        .unwrap();
    (
        text.lines().count(),
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn a_bad_panel_address_in_the_file_is_refused_with_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let (line, ok, err) = check_panel_section(dir.path(), "listen = \"panel:80\"\n");
    assert!(!ok);
    assert!(
        err.contains(&format!("panel.toml:{line}:")) && err.contains("hmi.listen"),
        "{err}"
    );
}

// --- In a real browser -------------------------------------------------------------------

/// chromedriver on a free port, and a headless chromium session on it.
struct Browser {
    driver: Child,
    profile: tempfile::TempDir,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.driver.kill();
        let _ = self.driver.wait();
        // A test that fails before closing its session leaves chromium running once its
        // driver is gone: end the processes of this session's own profile.
        let _ = Command::new("pkill")
            .args(["-f", "--"])
            .arg(format!("--user-data-dir={}", self.profile.path().display()))
            .stderr(Stdio::null())
            .status();
    }
}

async fn browser() -> (Browser, Client) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let driver = Command::new("chromedriver")
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver not found: install Debian's chromium and chromium-driver");
    let profile = tempfile::tempdir().unwrap();
    let b = Browser { driver, profile };
    let caps = json!({
        "goog:chromeOptions": {
            "binary": "/usr/bin/chromium",
            // As root in a container, with the machine's closed network: no sandbox, and no
            // background connections that would be refused.
            "args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-quic", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--window-size=800,1000",
                format!("--user-data-dir={}", b.profile.path().display()),
            ],
        }
    });
    let caps = caps.as_object().unwrap().clone();
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        match fantoccini::ClientBuilder::new(
            hyper_util::client::legacy::connect::HttpConnector::new(),
        )
        .capabilities(caps.clone())
        .connect(&format!("http://127.0.0.1:{port}"))
        .await
        {
            Ok(c) => return (b, c),
            Err(e) if Instant::now() < end => {
                let _ = e;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => panic!("no WebDriver session from chromedriver: {e}"),
        }
    }
}

async fn click(c: &Client, id: &str) {
    c.find(Locator::Id(id))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

async fn text(c: &Client, id: &str) -> String {
    c.find(Locator::Id(id)).await.unwrap().text().await.unwrap()
}

/// Waits up to `secs` for `cond` on the text of element `id`.
async fn wait_text(c: &Client, id: &str, secs: f64, cond: impl Fn(&str) -> bool) -> String {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    loop {
        let t = text(c, id).await;
        if cond(&t) {
            return t;
        }
        assert!(Instant::now() < end, "#{id} never matched; it shows {t:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The alarms the page lists, read in one script: the page rebuilds the list on every poll,
/// so elements found one call earlier can be gone (stale) by the next.
async fn alarms_shown(c: &Client) -> Vec<String> {
    let v = c
        .execute(
            "return [...document.querySelectorAll('#alarms li')].map((li) => li.dataset.alarm);",
            vec![],
        )
        .await
        .unwrap();
    serde_json::from_value(v).unwrap()
}

async fn status_in(st: &Station) -> Value {
    get_json_async(format!("{}/api/status", st.url)).await
}

/// Baffle position from the API, once it has not changed for `still_s`.
async fn settled_baffle(st: &Station, still_s: f64, secs: f64) -> f64 {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    let mut last: Option<f64> = None;
    let mut since = Instant::now();
    loop {
        let b = status_in(st).await["baffle_mm"].as_f64().unwrap();
        if last.is_none_or(|l| (b - l).abs() > 1e-6) {
            last = Some(b);
            since = Instant::now();
        } else if since.elapsed().as_secs_f64() >= still_s {
            return b;
        }
        assert!(
            Instant::now() < end,
            "the baffle never stood still; at {b} mm"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[test]
fn the_panel_in_chromium_shows_the_station_and_its_buttons_drive_the_plc() {
    one_at_a_time(panel_in_chromium());
}

async fn panel_in_chromium() {
    // No animals; the operator presses the e-stop at 6 s and releases it at 7 s, and turns
    // the selector to maintenance at 20 s.
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("panel.toml");
    let file = include_str!("../config/sim.toml")
        .replace("first_arrival_s = 2.0", "first_arrival_s = 1e9")
        + "\n[[plant.script]]\nat_s = 6.0\naction = \"press_estop\"\n\
           \n[[plant.script]]\nat_s = 7.0\naction = \"release_estop\"\n\
           \n[[plant.script]]\nat_s = 20.0\naction = \"auto_mode\"\non = false\n";
    std::fs::write(&cfg, file).unwrap();
    let st = Station::start(&["--config", cfg.to_str().unwrap()], state);
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", st.url)).await.unwrap();

    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    assert_eq!(text(&c, "station").await, "sim-1");

    // Pause and resume: the page's button, the PLC's state, and the page again.
    click(&c, "btn-pause").await;
    wait_text(&c, "btn-pause", 5.0, |t| t == "Resume feeding").await;
    assert_eq!(status_in(&st).await["inhibited"], true);
    assert!(text(&c, "state").await.contains("(feeding paused)"));
    click(&c, "btn-pause").await;
    wait_text(&c, "btn-pause", 5.0, |t| t == "Pause feeding").await;
    assert_eq!(status_in(&st).await["inhibited"], false);

    // The e-stop: shown as a state and a latched alarm.
    wait_text(&c, "state", 30.0, |t| t.starts_with("emergency stop")).await;
    let shown = alarms_shown(&c).await;
    assert!(shown.contains(&"estop_pressed".to_string()), "{shown:?}");
    let alarm_text = text(&c, "alarms").await;
    assert!(
        alarm_text.contains("Emergency stop pressed (reset needed)"),
        "{alarm_text}"
    );
    // Reset from the panel, as often as an operator would until the button is out again.
    let end = Instant::now() + Duration::from_secs(20);
    while !alarms_shown(&c).await.is_empty() {
        assert!(Instant::now() < end, "reset never accepted");
        click(&c, "btn-reset").await;
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    // The event reaches the panel's ring through the logger thread, a moment after the
    // status that cleared the alarm.
    wait_text(&c, "events", 5.0, |t| t.contains("reset accepted")).await;
    assert_eq!(status_in(&st).await["alarms"], json!([]));
    // A step of the wall clock as the page words it (the station's own clock cannot be
    // stepped by a test, so the event is given to the page's own function).
    for (by_ms, shown) in [
        (
            31_536_000_000i64,
            "clock stepped forward by 365 d: check the time",
        ),
        (
            -5_400_000,
            "clock stepped back by 1 h 30 min: check the time",
        ),
        (1_000, "clock stepped forward by 1 s: check the time"),
    ] {
        let got = c
            .execute(
                "return describe({kind: 'wall_clock_stepped', by_ms: arguments[0], from_wall_ms: 0});",
                vec![json!(by_ms)],
            )
            .await
            .unwrap();
        assert_eq!(got, json!(shown));
    }
    // A feed's end shows what kind of number its estimate is: "≤" for an upper bound (its
    // position went unread), "~" for the plan's mass; a basis not known shows the mass alone.
    for (basis, shown) in [
        (
            json!("upper_bound"),
            "feed #6 interrupted: ≤ 3260 g (upper bound) of 300 g",
        ),
        (
            json!("planned"),
            "feed #6 interrupted: ~ 3260 g (plan) of 300 g",
        ),
        (json!("positions"), "feed #6 interrupted: 3260 g of 300 g"),
        (Value::Null, "feed #6 interrupted: 3260 g of 300 g"),
    ] {
        let got = c
            .execute(
                "return describe({kind: 'feed_ended', feed_id: 6, tag: 300, \
                 outcome: 'interrupted', target_g: 300, estimated_g: 3259.5, \
                 basis: arguments[0]});",
                vec![basis],
            )
            .await
            .unwrap();
        assert_eq!(got, json!(shown));
    }

    // A feed's start says when the allowance trimmed it, and which limit did.
    for (trimmed, shown) in [
        (
            json!("meal 'morning' (06:00-09:00) has 180 g left of its 400 g share"),
            "feed #7: tag 300, 180 g (trimmed: meal 'morning' (06:00-09:00) has 180 g left \
             of its 400 g share)",
        ),
        (Value::Null, "feed #7: tag 300, 300 g"),
    ] {
        let got = c
            .execute(
                "return describe({kind: 'feed_planned', feed_id: 7, tag: 300, \
                 target_g: arguments[0] ? 180 : 300, predicted_g: 300, hold_ms: 500, \
                 trimmed: arguments[0]});",
                vec![trimmed],
            )
            .await
            .unwrap();
        assert_eq!(got, json!(shown));
    }

    // The page names each alarm as the program does (`Alarm::title`, which the program's
    // own texts use: a visit not fed for a standing alarm named it by its Rust name,
    // `ClockBehindLedger`, review s57), every alarm and no other.
    let shown = c.execute("return ALARM_TEXT;", vec![]).await.unwrap();
    let expected: serde_json::Map<String, Value> = plc::events::Alarm::ALL
        .iter()
        .map(|a| {
            (
                serde_json::to_value(a)
                    .unwrap()
                    .as_str()
                    .unwrap()
                    .to_string(),
                json!(a.title()),
            )
        })
        .collect();
    assert_eq!(shown, Value::Object(expected));

    // Every event that carries a reason or a figure shows it on the panel, not only its
    // kind's name (the events as the program serializes them).
    for (kind, shown) in [
        (
            EventKind::NoProfile {
                tag: 300,
                profile: "Lamb".into(),
            },
            "tag 300 not fed: its profile \"Lamb\" is not in the station file (or named twice)",
        ),
        (
            EventKind::RationNotFeasible {
                tag: 477,
                reason: "below the stroke mass".into(),
            },
            "tag 477 not fed: below the stroke mass",
        ),
        (
            EventKind::ResetReady {
                alarms: vec![Alarm::EstopPressed, Alarm::ServoLinkLost],
            },
            "the cause is gone: press reset to clear Emergency stop pressed, Servo drive not \
             answering",
        ),
        // The tag once, where the reason starts with it too.
        (
            EventKind::NotFed {
                tag: 236,
                reason: "tag 236: outside the meal windows (morning 06:00-09:00)".into(),
            },
            "tag 236 not fed: outside the meal windows (morning 06:00-09:00)",
        ),
        (
            EventKind::NotFed {
                tag: 236,
                reason: "tag 2360: not this one's".into(),
            },
            "tag 236 not fed: tag 2360: not this one's",
        ),
        (
            EventKind::PowerUpClose {
                fast: true,
                from_mm: Some(28.04),
                why: "the drive kept its reference".into(),
            },
            "closing the baffle at the feed speed from 28.0 mm: the drive kept its reference",
        ),
        (
            EventKind::PowerUpClose {
                fast: false,
                from_mm: None,
                why: "the drive has no reference".into(),
            },
            "reference run closes the baffle: the drive has no reference",
        ),
        (
            EventKind::DischargedOutsideFeed {
                estimated_g: 41.6,
                cause: "a jog in maintenance".into(),
                state: None,
            },
            "42 g left the hopper outside a feed: a jog in maintenance",
        ),
        (
            EventKind::AnimalLeft {
                feed_id: 4,
                tag: 236,
            },
            "feed #4: tag 236 left during its feed (not measured)",
        ),
        (
            EventKind::FillFall {
                knee_g: 3000.0,
                slope_pct_per_kg: 1.24,
            },
            "the rate falls as the bin empties (1.2 %/kg from 3000 g)",
        ),
        (
            EventKind::FeedingPaused { paused: true },
            "feeding paused: animals are not fed until it is resumed",
        ),
        (
            EventKind::FeedingPaused { paused: false },
            "feeding resumed",
        ),
        // The measured mass where the cell gave one (the ledger counts it; review s57).
        (
            EventKind::FeedEnded {
                feed_id: 3,
                tag: 477,
                outcome: plc::events::FeedOutcome::Completed,
                target_g: 700.0,
                estimated_g: 728.1,
                basis: Some(plc::ledger::EstimateBasis::Positions),
                measured_g: Some(696.3),
            },
            "feed #3 completed: 696 g measured (est 728 g) of 700 g",
        ),
        // Mode `learning` learns no preact: none shown (review s57).
        (
            EventKind::Learned {
                key: "A@28.0mm".into(),
                rate_factor: 1.03,
                preact_g: None,
                state: None,
            },
            "learned A@28.0mm: rate factor 1.030",
        ),
        (
            EventKind::Learned {
                key: "C@30.0mm".into(),
                rate_factor: 0.95,
                preact_g: Some(41.26),
                state: None,
            },
            "learned C@30.0mm: rate factor 0.950, preact 41.3 g",
        ),
    ] {
        let got = c
            .execute(
                "return describe(arguments[0]);",
                vec![serde_json::to_value(&kind).unwrap()],
            )
            .await
            .unwrap();
        assert_eq!(got, json!(shown), "{kind:?}");
    }

    // Jog buttons only in maintenance; there, holding one moves the baffle and letting go
    // stops it.
    assert!(
        !c.find(Locator::Id("btn-jog-up"))
            .await
            .unwrap()
            .is_enabled()
            .await
            .unwrap()
    );
    wait_text(&c, "state", 40.0, |t| t.starts_with("maintenance")).await;
    let jog = c.find(Locator::Id("btn-jog-up")).await.unwrap();
    let end = Instant::now() + Duration::from_secs(5);
    while !jog.is_enabled().await.unwrap() {
        assert!(Instant::now() < end, "jog button stays disabled in manual");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let start = settled_baffle(&st, 0.3, 10.0).await;
    // Read closed and at rest before the jog; not confirmed closed after it, naming the jog.
    wait_text(&c, "baffle-closed", 5.0, |t| t == "yes").await;
    let hold = MouseActions::new("finger".into())
        .then(PointerAction::MoveToElement {
            element: jog.clone(),
            duration: None,
            x: 0.0,
            y: 0.0,
        })
        .then(PointerAction::Down {
            button: MOUSE_BUTTON_LEFT,
        })
        .pause(Duration::from_millis(2500))
        .then(PointerAction::Up {
            button: MOUSE_BUTTON_LEFT,
        });
    c.perform_actions(hold).await.unwrap();
    let after = settled_baffle(&st, 0.5, 10.0).await;
    // 10 mm/s for 2.5 s: 25 mm, less the start-up of the first command and plus at most
    // one lease (0.5 s) had the `off` been lost.
    assert!(
        after - start > 18.0 && after - start < 31.0,
        "held 2.5 s: {start} -> {after} mm"
    );
    let shown = format!("{after:.1} mm");
    wait_text(&c, "baffle", 2.0, |t| t == shown).await;
    // Read open: said as open, with what opened it (before session 57 "not confirmed", as
    // for a baffle merely not read closed, while 600 g/s could pour out after a stop).
    let open = format!("no: open {after:.1} mm (a jog in maintenance)");
    wait_text(&c, "baffle-closed", 2.0, |t| t == open).await;

    // The panel goes away with the button held: the PLC ends the jog by itself.
    let down = c.find(Locator::Id("btn-jog-down")).await.unwrap();
    let press = MouseActions::new("finger2".into())
        .then(PointerAction::MoveToElement {
            element: down,
            duration: None,
            x: 0.0,
            y: 0.0,
        })
        .then(PointerAction::Down {
            button: MOUSE_BUTTON_LEFT,
        })
        .pause(Duration::from_millis(300));
    c.perform_actions(press).await.unwrap();
    // Away without a pointer-up, as a panel whose page is closed or crashes: whether the
    // page's last `off` gets out or not, the baffle must stop within a lease or so (the
    // lease alone is tested in tests/program.rs).
    c.goto("about:blank").await.unwrap();
    let gone = Instant::now();
    let left = settled_baffle(&st, 1.0, 10.0).await;
    let moving_s = gone.elapsed().as_secs_f64() - 1.0;
    assert!(
        left < after - 1.0,
        "jog down did not move: {after} -> {left}"
    );
    assert!(
        left > 0.5,
        "the jog ran on to the closed end after the panel left: {left} mm"
    );
    assert!(
        moving_s < 2.0,
        "moved for {moving_s} s after the panel left"
    );
    c.close().await.unwrap();
    drop(st);
}

#[test]
fn a_panel_with_a_token_acts_only_for_a_page_opened_with_it() {
    one_at_a_time(panel_with_a_token());
}

async fn panel_with_a_token() {
    // The station file names a token file beside it; no animals come.
    const TOKEN: &str = "c0ffee0ddba11f00d5eed5";
    let state = tempfile::tempdir().unwrap();
    std::fs::write(state.path().join("panel.token"), format!("{TOKEN}\n")).unwrap();
    let cfg = state.path().join("panel.toml");
    let file = include_str!("../config/sim.toml")
        .replace("first_arrival_s = 2.0", "first_arrival_s = 1e9")
        + "\n[hmi]\nlisten = \"127.0.0.1:0\"\ntoken_file = \"panel.token\"\n";
    std::fs::write(&cfg, file).unwrap();
    let st = Station::start(&["--config", cfg.to_str().unwrap()], state);
    // Over HTTP: the daemon took the file's token.
    let post = |auth: Option<String>| {
        let url = st.url.clone();
        async move {
            tokio::task::spawn_blocking(move || {
                post_command(&url, &json!({"command": "reset"}), auth.as_deref())
            })
            .await
            .unwrap()
        }
    };
    assert_eq!(post(None).await, 401);
    assert_eq!(post(Some(format!("Bearer {TOKEN}"))).await, 202);

    let (_b, c) = browser().await;
    // Opened without the token: the page reads, its buttons are disabled and one line says
    // why, in the technician's words (before, the buttons stayed enabled and a press
    // answered in HTTP terms).
    c.goto(&format!("{}/", st.url)).await.unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    let why = wait_text(&c, "access", 5.0, |t| !t.is_empty()).await;
    assert!(
        why.starts_with("this panel has no access token: open it with the link"),
        "{why}"
    );
    assert_eq!(buttons_disabled(&c).await, [true; 4]);
    click(&c, "btn-pause").await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(status_in(&st).await["inhibited"], false);
    assert_eq!(text(&c, "btn-pause").await, "Pause feeding");
    // The token added to the open page's address: it acts, and the token leaves the
    // address bar.
    open_with_token_and_pause(&c, &st, TOKEN).await;
    // The browser keeps it: a plain reload still acts.
    c.goto(&format!("{}/", st.url)).await.unwrap();
    wait_text(&c, "btn-pause", 10.0, |t| t == "Resume feeding").await;
    click(&c, "btn-pause").await;
    wait_text(&c, "btn-pause", 5.0, |t| t == "Pause feeding").await;
    assert_eq!(status_in(&st).await["inhibited"], false);
    c.close().await.unwrap();
    // A fresh browser started on the token's address, as a kiosk is.
    let (_b2, k) = browser().await;
    open_with_token_and_pause(&k, &st, TOKEN).await;
    k.close().await.unwrap();
}

/// Opens the page with `token` in its address, checks that the token left the address
/// bar, and pauses feeding from the page.
async fn open_with_token_and_pause(c: &Client, st: &Station, token: &str) {
    c.goto(&format!("{}/#token={token}", st.url)).await.unwrap();
    wait_text(c, "link", 10.0, |t| t == "connected").await;
    let shown = c.current_url().await.unwrap();
    assert!(
        !shown.as_str().contains(token),
        "the address still shows the token: {shown}"
    );
    // The buttons come back with the next status the page reads.
    let end = Instant::now() + Duration::from_secs(5);
    while buttons_disabled(c).await[1] {
        assert!(Instant::now() < end, "pause stays disabled with the token");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(text(c, "access").await, "");
    click(c, "btn-pause").await;
    wait_text(c, "btn-pause", 5.0, |t| t == "Resume feeding").await;
    assert_eq!(status_in(st).await["inhibited"], true);
}

#[test]
fn a_bad_panel_token_file_is_refused_with_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let section = "listen = \"127.0.0.1:0\"\ntoken_file = \"panel.token\"\n";
    // Missing, too short, two words: each refused at the key, saying what is wrong.
    for (content, says) in [
        (None, "cannot read"),
        (Some("short\n"), "at least 16"),
        (Some("0123456789abcdef 0123456789abcdef\n"), "one word"),
    ] {
        if let Some(t) = content {
            std::fs::write(dir.path().join("panel.token"), t).unwrap();
        }
        let (line, ok, err) = check_panel_section(dir.path(), section);
        assert!(!ok, "{content:?} passed the check");
        assert!(
            err.contains(&format!("panel.toml:{line}:"))
                && err.contains("hmi.token_file")
                && err.contains(says),
            "{content:?}: {err}"
        );
    }
    std::fs::write(dir.path().join("panel.token"), "0123456789abcdef\n").unwrap();
    let (_, ok, err) = check_panel_section(dir.path(), section);
    assert!(ok, "{err}");
}

#[test]
fn the_page_shows_a_lost_station_and_follows_its_restart() {
    one_at_a_time(lost_and_restarted_station());
}

async fn lost_and_restarted_station() {
    let first = Station::start(&[], tempfile::tempdir().unwrap());
    let addr = first.url.trim_start_matches("http://").to_string();
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", first.url)).await.unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    wait_text(&c, "events", 10.0, |t| t.contains("state: idle")).await;
    let (ok, _) = tokio::task::spawn_blocking(move || first.stop())
        .await
        .unwrap();
    assert!(ok);
    wait_text(&c, "link", 5.0, |t| t == "no connection to the station").await;
    // The same address again: a new run, numbered from 1.
    let second = tokio::task::spawn_blocking(move || {
        Station::start_on(&addr, &[], tempfile::tempdir().unwrap())
    })
    .await
    .unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    // Until the page has taken the new run's numbering, its list is still the first run's.
    let new_run = get_json_async(format!("{}/api/events", second.url)).await["run"].clone();
    let end = Instant::now() + Duration::from_secs(10);
    while c.execute("return run;", vec![]).await.unwrap() != new_run {
        assert!(Instant::now() < end, "the page never took run {new_run}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let events = wait_text(&c, "events", 10.0, |t| t.contains("state: idle")).await;
    // Today's table lists the roster from the new station's ledger.
    let intake = wait_text(&c, "intake", 10.0, |t| t.contains("ram-477 (477)")).await;
    assert!(intake.contains("ewe-236 (236)"), "{intake}");
    // Only the second run's events: one power-up, and no shutdown of the first run.
    assert_eq!(events.matches("state: power-up").count(), 1, "{events}");
    assert!(!events.contains("state: off"), "{events}");
    c.close().await.unwrap();
    drop(second);
}

#[test]
fn the_page_shows_a_station_that_stops_answering_and_polls_on() {
    one_at_a_time(stalled_station());
}

/// Whether the page marks what it shows as stale, whether the state banner is greyed
/// (drawn less than opaque), and the "as of" note beside the link.
async fn stale_shown(c: &Client) -> (bool, bool, String) {
    let v = c
        .execute(
            "return [document.body.classList.contains('stale'), \
                     getComputedStyle(document.getElementById('state')).opacity < 1, \
                     (document.getElementById('updated') || {}).textContent || ''];",
            vec![],
        )
        .await
        .unwrap();
    serde_json::from_value(v).unwrap()
}

/// Whether the reset, pause, jog-up and jog-down buttons are disabled.
async fn buttons_disabled(c: &Client) -> [bool; 4] {
    let v = c
        .execute(
            "return ['btn-reset', 'btn-pause', 'btn-jog-up', 'btn-jog-down']\
             .map((id) => document.getElementById(id).disabled);",
            vec![],
        )
        .await
        .unwrap();
    let b: Vec<bool> = serde_json::from_value(v).unwrap();
    [b[0], b[1], b[2], b[3]]
}

async fn stalled_station() {
    // The real daemon stopped with SIGSTOP: the kernel still accepts the page's connections
    // and takes its requests, but nothing answers (a hung process or host). Without the
    // page's deadlines its poll waited for good and it went on showing "connected".
    let st = Station::start(&[], tempfile::tempdir().unwrap());
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", st.url)).await.unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    wait_text(&c, "intake", 10.0, |t| t.contains("ram-477 (477)")).await;
    assert_eq!(stale_shown(&c).await, (false, false, String::new()));
    st.signal("STOP");
    let stopped = Instant::now();
    // The status poll's deadline is 750 ms: within a few seconds it says so.
    wait_text(&c, "link", 3.0, |t| t == "no connection to the station").await;
    let lost_after = stopped.elapsed();
    // What it shows is the last answer's, greyed, with when that was.
    let (stale, grey, note) = stale_shown(&c).await;
    assert!(
        stale && grey && note.starts_with("shown as of "),
        "{stale} {grey} {note:?}"
    );
    assert!(text(&c, "baffle").await.ends_with(" mm"));
    // No command can be confirmed by a station that does not answer: the buttons are off.
    assert_eq!(buttons_disabled(&c).await, [true; 4]);
    // The intake poll (every 5 s, 5 s deadline) marks its table too.
    wait_text(&c, "intake-msg", 12.0, |t| t.contains("not updated since")).await;
    let intake_after = stopped.elapsed();
    // The polls went on: the station answering again is followed at once.
    st.signal("CONT");
    let resumed = Instant::now();
    wait_text(&c, "link", 5.0, |t| t == "connected").await;
    let back_after = resumed.elapsed();
    assert_eq!(stale_shown(&c).await, (false, false, String::new()));
    // Reset and pause are back; the jogs only in maintenance (the station is automatic).
    assert_eq!(buttons_disabled(&c).await, [false, false, true, true]);
    wait_text(&c, "intake-msg", 12.0, |t| t.is_empty()).await;
    eprintln!(
        "stopped: no connection shown after {lost_after:?}, intake stale after \
         {intake_after:?}; continued: connected after {back_after:?}"
    );
    c.close().await.unwrap();
    drop(st);
}

#[test]
fn the_scan_benchmark_polls_the_panel_and_reports_it() {
    // Plumbing only (the figures are README's): the third run serves the panel, the poller
    // is answered, and its counts reach the JSON.
    let _one = heavy();
    let out = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["bench", "scan", "--seconds", "2", "--panel-clients", "1"])
        .args(["--panel-interval-ms", "50", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = &v["with_panel"];
    assert_eq!(p["clients"], 1);
    // 2 s less the last 0.3 s at one status-and-events pair per 50 ms or slower.
    let n = p["requests"].as_u64().unwrap();
    assert!((10..=2 * 34).contains(&n), "{p}");
    assert_eq!(p["errors"], 0, "{p}");
    assert!(p["scan"]["cycles"].as_u64().unwrap() > 1000, "{p}");
}

#[test]
fn a_panel_session_is_in_the_trace_and_replays_exactly() {
    use feedstation::trace::{Trace, replay};
    use plc::program::Command as Plc;
    // No animals; the selector goes to maintenance at 1 s.
    let state = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let cfg = state.path().join("panel.toml");
    let trace = out.path().join("panel.jsonl");
    let file = include_str!("../config/sim.toml")
        .replace("first_arrival_s = 2.0", "first_arrival_s = 1e9")
        + "\n[[plant.script]]\nat_s = 1.0\naction = \"auto_mode\"\non = false\n";
    std::fs::write(&cfg, file).unwrap();
    let st = Station::start(
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--record",
            trace.to_str().unwrap(),
        ],
        state,
    );
    st.wait_status(10.0, "maintenance", |s| s["state"] == "manual");
    for _ in 0..7 {
        st.command(json!({"command": "jog_up", "on": true}));
        std::thread::sleep(Duration::from_millis(150));
    }
    st.command(json!({"command": "jog_up", "on": false}));
    st.command(json!({"command": "inhibit", "on": true}));
    st.wait_status(5.0, "paused", |s| s["inhibited"] == true);
    let moved = st.status()["baffle_mm"].as_f64().unwrap();
    assert!(moved > 5.0, "jogged to {moved} mm");
    let (ok, _) = st.stop();
    assert!(ok);

    let t = Trace::load(&trace).unwrap();
    // Every panel command reached the scan and the trace, in order, then the daemon's stop.
    let taken: Vec<Plc> = t.records.iter().flat_map(|r| r.commands.clone()).collect();
    let mut want = vec![Plc::JogUp { on: true }; 7];
    want.extend([
        Plc::JogUp { on: false },
        Plc::Inhibit { on: true },
        Plc::Shutdown,
    ]);
    assert_eq!(taken, want);
    // The replay issues the same servo commands at the same scan times.
    let recorded = t.recorded_commands();
    let replayed = replay(&t).unwrap();
    assert_eq!(recorded, replayed);
    assert!(
        recorded
            .iter()
            .any(|c| matches!(c.1.kind, plc::image::ServoCommandKind::MoveAbs { .. })),
        "no jog move recorded: {recorded:?}"
    );
}

// --- From the review of the touch panel; each failed before its fix ---------------------

/// Hold-to-run: a finger that presses **Jog up**, slides off onto the header, comes back
/// onto the button and lifts 2.5 s after the press moves the baffle only while it was on
/// the button the first time, and the page says why it stopped. Before the fix the button
/// held the pointer (`setPointerCapture`) and stopped only at its release: the jog ran the
/// whole 2.5 s (the review: slid off and held 2 s, 0 -> 23.3 mm). Also: every `on` and the
/// `off` of the press carry the same press id (the daemon logs it).
#[test]
fn a_finger_sliding_off_a_jog_button_stops_the_jog() {
    one_at_a_time(finger_slides_off());
}

async fn finger_slides_off() {
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("panel.toml");
    let file = include_str!("../config/sim.toml")
        .replace("first_arrival_s = 2.0", "first_arrival_s = 1e9")
        + "\n[[plant.script]]\nat_s = 1.0\naction = \"auto_mode\"\non = false\n";
    std::fs::write(&cfg, file).unwrap();
    let st = Station::start(&["--config", cfg.to_str().unwrap()], state);
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", st.url)).await.unwrap();
    wait_text(&c, "state", 20.0, |t| t.starts_with("maintenance")).await;
    let jog = c.find(Locator::Id("btn-jog-up")).await.unwrap();
    let end = Instant::now() + Duration::from_secs(5);
    while !jog.is_enabled().await.unwrap() {
        assert!(Instant::now() < end, "jog button stays disabled in manual");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let start = settled_baffle(&st, 0.3, 10.0).await;
    let header = c.find(Locator::Css("h1")).await.unwrap();
    let slide = TouchActions::new("finger".into())
        .then(PointerAction::MoveToElement {
            element: jog.clone(),
            duration: None,
            x: 0.0,
            y: 0.0,
        })
        .then(PointerAction::Down {
            button: MOUSE_BUTTON_LEFT,
        })
        .pause(Duration::from_millis(300))
        .then(PointerAction::MoveToElement {
            element: header,
            duration: Some(Duration::from_millis(100)),
            x: 0.0,
            y: 0.0,
        })
        .pause(Duration::from_millis(600))
        .then(PointerAction::MoveToElement {
            element: jog.clone(),
            duration: Some(Duration::from_millis(100)),
            x: 0.0,
            y: 0.0,
        })
        .pause(Duration::from_millis(1400))
        .then(PointerAction::Up {
            button: MOUSE_BUTTON_LEFT,
        });
    c.perform_actions(slide).await.unwrap();
    let after = settled_baffle(&st, 0.5, 10.0).await;
    eprintln!("slid off: {start} -> {after} mm");
    // 0.3 s on the button at 10 mm/s, less the start-up: about 3 mm; 2.5 s held: 25 mm.
    assert!(
        after - start > 0.5 && after - start < 8.0,
        "pressed 0.3 s, slid off and back, lifted at 2.5 s: {start} -> {after} mm"
    );
    let msg = text(&c, "msg").await;
    assert!(msg.contains("left the button"), "{msg:?}");
    // The press's commands carry one id, the page's. The press and the release are logged
    // once each at INFO (with where the baffle was); the renewals, every 150 ms while
    // held, only at DEBUG (before, every renewal was an INFO `hmi command queued`).
    let log = st.log.lock().unwrap().clone();
    let jog_lines: Vec<&String> = log
        .iter()
        .filter(|l| l.contains("command=\"jog up\""))
        .collect();
    let ids: Vec<&str> = jog_lines
        .iter()
        .filter(|l| l.contains("hmi jog pressed") || l.contains("hmi jog released"))
        .map(|l| l.split("press=").nth(1).unwrap_or("-").trim())
        .collect();
    assert_eq!(ids.len(), 2, "one press, one release: {jog_lines:#?}");
    assert!(
        !jog_lines.iter().any(|l| l.contains("hmi command queued")),
        "renewals at INFO: {jog_lines:#?}"
    );
    assert!(
        jog_lines
            .iter()
            .any(|l| l.contains("hmi jog released") && l.contains("from_mm=")),
        "{jog_lines:#?}"
    );
    assert!(
        ids.iter().all(|i| *i == ids[0] && i.parse::<u64>().is_ok()),
        "{ids:?}"
    );
    c.close().await.unwrap();
    drop(st);
}

/// A malformed %-escape in the token of the address (`/#token=abc%zz`): the page says
/// `bad token in the address`, takes the fragment out of the address and runs on. Before
/// the fix `decodeURIComponent` threw at the script's top level and the page stayed at
/// `connecting…` for good.
#[test]
fn a_malformed_token_in_the_address_is_reported_and_the_page_runs() {
    one_at_a_time(malformed_token());
}

async fn malformed_token() {
    let panel = Panel::start(Some(idle_status()), None);
    let (_b, c) = browser().await;
    c.goto(&format!("{}/#token=abc%zz", panel.url))
        .await
        .unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    let msg = text(&c, "msg").await;
    assert!(msg.contains("bad token in the address"), "{msg:?}");
    let shown = c.current_url().await.unwrap();
    assert!(!shown.as_str().contains("abc"), "{shown}");
    c.close().await.unwrap();
}

/// A station that answers `/api/status` with an error (503, its scan not running) shows
/// the server's message, not `no connection to the station`: the connection is fine, the
/// station is not. Before the fix the page threw the answer's `error` away.
#[test]
fn the_page_shows_the_station_s_own_error() {
    one_at_a_time(station_error_shown());
}

async fn station_error_shown() {
    // The scan gone: its status sender dropped.
    let panel = Panel::start(None, None);
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", panel.url)).await.unwrap();
    wait_text(&c, "link", 10.0, |t| {
        t == "the PLC scan is not running: state unknown"
    })
    .await;
    assert_eq!(buttons_disabled(&c).await, [true; 4]);
    c.close().await.unwrap();
}

/// An intake answer that is an error (the ledger's 500) is no update of the table: when the
/// station then stops answering, the table says `not updated` without a time, as it never
/// had one. Before the fix the error's arrival was taken for an update (`not updated since`
/// the 500's time).
#[test]
fn an_intake_error_is_not_an_update_of_the_table() {
    one_at_a_time(intake_error_is_no_update());
}

async fn intake_error_is_no_update() {
    let panel = Panel::start(Some(idle_status()), Some("ledger.db: locked"));
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", panel.url)).await.unwrap();
    wait_text(&c, "intake-msg", 10.0, |t| {
        t.contains("intake report: ledger.db: locked")
    })
    .await;
    drop(panel);
    wait_text(&c, "link", 5.0, |t| t == "no connection to the station").await;
    let msg = wait_text(&c, "intake-msg", 12.0, |t| t.starts_with("not updated")).await;
    assert!(!msg.contains("since"), "{msg:?}");
    c.close().await.unwrap();
}

/// A scan thread alive but not cycling leaves its last status in place, served with a
/// 200: the page sees the scan count stand still and says so, greyed, with the buttons
/// off; once the count moves again it is connected. Before the fix it showed `connected`.
#[test]
fn a_scan_that_stopped_cycling_is_shown_as_not_current() {
    one_at_a_time(stuck_scan());
}

async fn stuck_scan() {
    let panel = Panel::start(Some(idle_status()), None);
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", panel.url)).await.unwrap();
    // At least one poll connected (the count is new to the page), then it stands still.
    let shown = wait_text(&c, "link", 10.0, |t| t.contains("scan has stopped")).await;
    assert!(shown.contains("not current"), "{shown}");
    let (stale, grey, note) = stale_shown(&c).await;
    assert!(
        stale && grey && note.starts_with("shown as of "),
        "{stale} {grey} {note:?}"
    );
    assert_eq!(buttons_disabled(&c).await, [true; 4]);
    // The scan cycles again.
    let tx = panel.status.clone().unwrap();
    let run = Arc::new(std::sync::atomic::AtomicBool::new(true));
    let going = run.clone();
    let ticker = std::thread::spawn(move || {
        while going.load(std::sync::atomic::Ordering::Relaxed) {
            tx.send_modify(|s| s.counters.scans += 50);
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    wait_text(&c, "link", 5.0, |t| t == "connected").await;
    run.store(false, std::sync::atomic::Ordering::Relaxed);
    ticker.join().unwrap();
    c.close().await.unwrap();
}

/// Small things of the review: why the jogs are disabled is visible text (it was only a
/// `title` tooltip, which a touch screen never shows); the connection label and the message
/// area are `aria-live` regions (they were not); every disabled button's label has a
/// contrast of at least 4.5:1 on its background (white on #90a4ae was 2.6:1, and a
/// disabled **Reset** kept its orange, looking enabled).
#[test]
fn the_page_says_why_jogs_are_off_and_is_readable() {
    one_at_a_time(readable_page());
}

async fn readable_page() {
    let panel = Panel::start(Some(idle_status()), None);
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", panel.url)).await.unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    let note = c
        .execute(
            "const n = document.getElementById('jog-note'); \
             return n ? [n.innerText, n.offsetHeight > 0] : ['(no #jog-note)', false];",
            vec![],
        )
        .await
        .unwrap();
    let (note, shown): (String, bool) = serde_json::from_value(note).unwrap();
    assert!(shown && note.contains("maintenance mode"), "{note:?}");
    for id in ["link", "msg"] {
        let live = c
            .execute(
                "return document.getElementById(arguments[0]).getAttribute('aria-live');",
                vec![json!(id)],
            )
            .await
            .unwrap();
        assert_eq!(live, json!("polite"), "#{id}");
    }
    // Each button disabled in turn, its label's contrast (WCAG 2's relative luminance).
    let ratios = c
        .execute(
            r#"const lum = (c) => { const [r, g, b] = c.match(/[\d.]+/g).slice(0, 3).map((v) => {
                 v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; });
               return 0.2126 * r + 0.7152 * g + 0.0722 * b; };
               return [...document.querySelectorAll('button')].map((b) => {
                 const was = b.disabled; b.disabled = true;
                 const s = getComputedStyle(b);
                 const [l1, l2] = [lum(s.color), lum(s.backgroundColor)].sort((x, y) => y - x);
                 b.disabled = was;
                 return [b.id, (l1 + 0.05) / (l2 + 0.05)]; });"#,
            vec![],
        )
        .await
        .unwrap();
    let ratios: Vec<(String, f64)> = serde_json::from_value(ratios).unwrap();
    assert_eq!(ratios.len(), 4, "{ratios:?}");
    for (id, r) in &ratios {
        assert!(*r >= 4.5, "disabled #{id}: contrast {r:.2}:1 ({ratios:?})");
    }
    // In maintenance the note goes.
    panel
        .status
        .as_ref()
        .unwrap()
        .send_modify(|s| s.state = "manual".into());
    wait_text(&c, "state", 5.0, |t| t.starts_with("maintenance")).await;
    let gone = c
        .execute(
            "return document.getElementById('jog-note').offsetHeight === 0;",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(gone, json!(true));
    c.close().await.unwrap();
}

/// A status of an idle station whose scan count moves only when a test moves it.
fn idle_status() -> plc::scan::Status {
    let mut s = plc::scan::Status {
        state: "idle".into(),
        ..Default::default()
    };
    s.counters.scans = 1000;
    s
}

/// The panel's server alone, in this process (`hmi_api::serve` on its own thread), with a
/// status the test sets (`None`: the scan gone, its sender dropped) and an intake report
/// that fails with `intake_error` (or lists nobody).
struct Panel {
    url: String,
    /// The events the panel serves (a test pushes them).
    events: hmi_api::EventLog,
    status: Option<tokio::sync::watch::Sender<plc::scan::Status>>,
    _commands: std::sync::mpsc::Receiver<plc::program::Command>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
}

#[derive(Debug)]
struct FixedReport(Result<Value, String>);

impl hmi_api::Reports for FixedReport {
    fn intake_today(&self) -> Result<Value, String> {
        self.0.clone()
    }
}

impl Panel {
    fn start(status: Option<plc::scan::Status>, intake_error: Option<&str>) -> Panel {
        Panel::start_with(status, intake_error, None, None)
    }

    /// The same with an access token and the station's time zone.
    fn start_with(
        status: Option<plc::scan::Status>,
        intake_error: Option<&str>,
        token: Option<&str>,
        time_zone: Option<&str>,
    ) -> Panel {
        let events = hmi_api::EventLog::default();
        let (cmd_tx, commands) = std::sync::mpsc::channel();
        let (tx, rx) = tokio::sync::watch::channel(status.clone().unwrap_or_default());
        let report = match intake_error {
            Some(e) => Err(e.to_string()),
            None => Ok(json!([])),
        };
        let hmi = hmi_api::Hmi {
            station: "panel-only".into(),
            status: rx,
            commands: cmd_tx,
            events: events.clone(),
            reports: Some(Arc::new(FixedReport(report))),
            token: token.map(str::to_string),
            hosts: vec![],
            time_zone: time_zone.map(str::to_string),
        };
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
                addr_tx.send(l.local_addr().unwrap()).unwrap();
                let _ = hmi_api::serve(l, hmi, async {
                    let _ = stopped.await;
                })
                .await;
            });
            // The runtime's drop closes every connection still open.
        });
        let addr = addr_rx.recv_timeout(Duration::from_secs(10)).unwrap();
        Panel {
            url: format!("http://{addr}"),
            events,
            status: status.map(|_| tx),
            _commands: commands,
            stop: Some(stop),
        }
    }
}

impl Drop for Panel {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

/// A command under a host name that is not the station's (DNS rebinding) is refused with a
/// 403 and nothing queued, unless the name is listed in the station file's `[hmi] hosts`; the
/// station's IP address passes. Before the fix every host was taken.
#[test]
fn a_command_under_a_foreign_host_name_is_refused_unless_listed() {
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("station.toml");
    std::fs::write(
        &cfg,
        format!(
            "{}\n[hmi]\nlisten = \"127.0.0.1:0\"\nhosts = [\"station-3.farm.example\", \"panel.lan\"]\n",
            include_str!("../config/sim.toml")
        ),
    )
    .unwrap();
    let st = Station::start(&["--config", cfg.to_str().unwrap()], state);
    let addr = st.url.trim_start_matches("http://").to_string();
    let post = |host: &str| {
        use std::io::{Read, Write};
        let body = r#"{"command":"inhibit","on":true}"#;
        let mut c = std::net::TcpStream::connect(&addr).unwrap();
        c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        write!(
            c,
            "POST /api/command HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .unwrap();
        let mut a = String::new();
        let _ = c.read_to_string(&mut a);
        a
    };
    let a = post("attacker.example");
    assert!(a.starts_with("HTTP/1.1 403"), "{a}");
    assert!(a.contains("[hmi] hosts"), "{a}");
    assert_eq!(st.status()["inhibited"], false);
    for host in ["STATION-3.farm.example:8080", "panel.lan", &addr] {
        let a = post(host);
        assert!(a.starts_with("HTTP/1.1 202"), "{host}: {a}");
    }
    st.wait_status(5.0, "paused", |s| s["inhibited"] == true);
}

/// An event for the panel's ring, at wall time `wall_ms`.
fn event(wall_ms: i64, kind: plc::events::EventKind) -> plc::events::Event {
    plc::events::Event {
        t_ms: 0.0,
        wall_ms,
        kind,
    }
}

/// The bottom of element `id` in the page (document coordinates, px): at 800 px wide it is
/// above the fold of a 800×480 panel when at most 480. The page has no height-dependent
/// layout (no `vh`), so a taller window lays it out as the panel does.
async fn bottom_of(c: &Client, id: &str) -> f64 {
    let v = c
        .execute(
            "const e = document.getElementById(arguments[0]); \
             return e.getBoundingClientRect().bottom + window.scrollY;",
            vec![json!(id)],
        )
        .await
        .unwrap();
    v.as_f64().unwrap()
}

/// At 800×480, in an e-stop and in maintenance: the baffle's position and the message line
/// are above the fold (before, the baffle sat at 484-508 px); a refused reset says why in
/// the message line, which clears at the next state change; alarms show their detail (the
/// drive's code) and what to do; states are words; the jog line names the e-stop; times
/// are the station's zone, 24 h; a repeat names its tag.
#[test]
fn the_page_at_800x480_shows_the_baffle_and_why_a_reset_was_refused() {
    one_at_a_time(page_at_800x480());
}

async fn page_at_800x480() {
    use plc::events::{Alarm, EventKind, ResetRefused};
    let mut status = idle_status();
    status.state = "estop".into();
    status.alarms = vec![Alarm::EstopPressed, Alarm::ServoAlarm];
    status.baffle_mm = Some(12.34);
    status.feed_id = Some(2);
    status.feed_estimated_g = Some(8742.3);
    let panel = Panel::start_with(Some(status), None, None, Some("Asia/Shanghai"));
    // 2026-12-25 09:45:32 UTC: 17:45:32 in Shanghai.
    let wall = 1_798_191_932_000;
    for (alarm, detail) in [
        (Alarm::EstopPressed, "emergency stop pressed"),
        (Alarm::ServoAlarm, "servo drive alarm code 33"),
    ] {
        panel.events.push(event(
            wall,
            EventKind::AlarmRaised {
                alarm,
                detail: detail.into(),
            },
        ));
    }
    panel
        .events
        .push(event(wall, EventKind::TagRepeatIgnored { tag: 300 }));
    let (_b, c) = browser().await;
    c.set_window_size(800, 1000).await.unwrap();
    c.goto(&format!("{}/", panel.url)).await.unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    let width = c
        .execute("return window.innerWidth;", vec![])
        .await
        .unwrap();
    assert_eq!(width, json!(800));

    let state = text(&c, "state").await;
    assert!(state.starts_with("emergency stop"), "{state:?}");
    assert_eq!(text(&c, "baffle").await, "12.3 mm");
    // What the feed held open by the stop has dispensed so far (review s57).
    assert_eq!(text(&c, "feed").await, "#2 (8742 g so far, estimated)");
    let alarms = text(&c, "alarms").await;
    assert!(alarms.contains("servo drive alarm code 33"), "{alarms}");
    assert!(
        alarms.contains("what to do: release the emergency stop, then press reset"),
        "{alarms}"
    );
    assert!(
        !alarms.contains("Emergency stop pressed (reset needed): emergency stop pressed"),
        "the detail repeats the name: {alarms}"
    );
    // Waited for: a poll that timed out on a busy machine says "not connected" meanwhile.
    let note = wait_text(&c, "jog-note", 5.0, |t| t.contains("emergency stop")).await;
    assert!(!note.contains("selector"), "{note:?}");
    let events = wait_text(&c, "events", 5.0, |t| t.contains("tag 300")).await;
    assert!(
        events.contains("17:45:32"),
        "not the station's zone, 24 h: {events}"
    );
    assert!(
        events.contains("tag 300 again within its repeat window"),
        "{events}"
    );

    // A reset pressed while the e-stop is held: the program refuses it and says why.
    // Pressed again if a poll that timed out on a busy machine had disabled it.
    let end = Instant::now() + Duration::from_secs(10);
    while text(&c, "msg").await != "reset sent" {
        assert!(Instant::now() < end, "the reset was never sent");
        if !buttons_disabled(&c).await[0] {
            click(&c, "btn-reset").await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    panel.events.push(event(
        wall + 1000,
        EventKind::Reset {
            accepted: false,
            refused: Some(ResetRefused::EstopPressed),
        },
    ));
    let msg = wait_text(&c, "msg", 5.0, |t| t != "reset sent").await;
    assert_eq!(
        msg,
        "reset refused: the emergency stop is still pressed: release it, then reset"
    );
    for id in ["baffle", "msg", "btn-reset"] {
        let b = bottom_of(&c, id).await;
        assert!(b <= 480.0, "#{id} ends at {b} px, below the fold of 480");
    }
    // The e-stop released (the station still in its stop, the alarms latched): the message
    // line and the remedies say the reset is all that is left (before, both went on saying
    // "release it" to someone who just had; review s57).
    panel
        .status
        .as_ref()
        .unwrap()
        .send_modify(|s| s.reset_ready = true);
    wait_text(&c, "msg", 5.0, |t| t == "the cause is gone: press reset").await;
    let alarms = wait_text(&c, "alarms", 5.0, |t| t.contains("the cause is gone")).await;
    assert!(!alarms.contains("release the emergency stop"), "{alarms}");
    // The drive not answering: the baffle is unknown for that reason, not for a reference.
    panel.status.as_ref().unwrap().send_modify(|s| {
        s.reset_ready = false;
        s.baffle_mm = None;
        s.alarms = vec![Alarm::EstopPressed, Alarm::ServoLinkLost];
    });
    wait_text(&c, "baffle", 5.0, |t| t == "unknown (drive not answering)").await;
    // Stale once the state changes.
    panel.status.as_ref().unwrap().send_modify(|s| {
        s.state = "manual".into();
        s.alarms.clear();
    });
    wait_text(&c, "state", 5.0, |t| t.starts_with("maintenance")).await;
    wait_text(&c, "msg", 5.0, |t| t.is_empty()).await;
    // In maintenance, while a jog could be held: the baffle above the fold, beside the
    // buttons' top.
    for id in ["baffle", "btn-jog-up"] {
        let b = bottom_of(&c, id).await;
        assert!(b <= 480.0, "#{id} ends at {b} px in maintenance");
    }
    c.close().await.unwrap();
}

/// The page's words for the program's states (the API keeps its ids).
#[test]
fn the_page_names_states_in_words() {
    one_at_a_time(state_words());
}

async fn state_words() {
    let panel = Panel::start(Some(idle_status()), None);
    let (_b, c) = browser().await;
    c.goto(&format!("{}/", panel.url)).await.unwrap();
    wait_text(&c, "link", 10.0, |t| t == "connected").await;
    let v = c
        .execute(
            "return ['manual', 'power_up', 'await_intent', 'estop', 'idle'].map(stateText);",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(
        v,
        json!([
            "maintenance",
            "power-up",
            "waiting for the ledger",
            "emergency stop",
            "idle"
        ])
    );
    panel
        .status
        .as_ref()
        .unwrap()
        .send_modify(|s| s.inhibited = true);
    wait_text(&c, "state", 5.0, |t| t.starts_with("idle (feeding paused)")).await;
    c.close().await.unwrap();
}
