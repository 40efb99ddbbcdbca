//! The station's touch panel: an HTTP endpoint and the web page it serves.
//!
//! The panel reads what the scan publishes (the [`plc::scan::Status`] snapshot and the
//! [`plc::events::Event`] stream) and changes outputs only through the PLC's command queue:
//! every button becomes a [`plc::program::Command`] that the next scan takes. Nothing here
//! touches the process image, the field bus or the ledger.
//!
//! Endpoints (JSON unless said otherwise):
//! - `GET /`: the panel page (HTML, no external assets);
//! - `GET /api/status`: station name, program state, raised alarms (with whether each
//!   latches, the detail it was raised with and what to do, [`Alarm::remedy`]), the pause
//!   flag, the baffle's position, counters, the feed in progress, whether commands need the
//!   access token and the station's time zone (the page shows times in it);
//! - `GET /api/events?since=N&run=R`: the events after sequence number `N` from a ring of
//!   the latest [`EVENT_RING`], with the `next` number to ask from and the `run` they are
//!   numbered in; a client that names another run (the station restarted since its last
//!   poll) gets the whole ring and `restarted: true`;
//! - `GET /api/intake`: today's intake per animal against its allowance, from the
//!   ledger through the daemon's [`Reports`] (404 when the station keeps no ledger);
//! - `POST /api/command`: one command as `{"command": "reset"}`, `{"command": "inhibit",
//!   "on": true}`, `{"command": "jog_up", "on": true}` or `jog_down`; answers 202 once it
//!   is queued. A commanded jog is a lease that the PLC ends
//!   ([`plc::program::COMMAND_JOG_LEASE_MS`]); the page renews it while a jog button is
//!   held. `shutdown` is refused (403): the service manager stops the controller; so is
//!   `io_ended`, the daemon's word that its devices ended. A
//!   command's body must arrive within [`COMMAND_BODY_TIMEOUT`] of its headers (408
//!   otherwise: a jog held up on the way must not start the baffle late) and fit
//!   [`COMMAND_BODY_LIMIT`] (413); a field the command does not have is refused (400).
//!   With the scan ended, `/api/status` answers 503 rather than its last snapshot.
//!
//! **Jog presses.** The page names each press of a jog button with a random id and sends
//! it as `"press": N` with every `on` and the `off` of that press (`press` is the panel's
//! field, not the PLC's: it is taken off before the command is parsed, and refused on
//! any other command). The server remembers, per direction, the latest [`PRESS_MEMORY`]
//! presses and whether each was released, and refuses (409) an `on` of a released press:
//! a renewal or a first `on` held up in the network that arrives after its `off` cannot
//! restart the jog (an `off` seen before its press's first `on` releases the press too).
//! An `off` without an id (curl) releases every press seen before it; an `on` without an
//! id is refused only when its request began before a release of that direction was
//! queued.
//!
//! **Host and origin.** A command is refused (403) unless its `Host` is an IP address,
//! `localhost`, this machine's name (the kernel's host name, also with `.local`) or a
//! name listed in [`Hmi::hosts`] (the station file's `[hmi] hosts`), and, when it has an `Origin`
//! header, that origin is the request's own host: a page served under another name
//! (DNS rebinding) or from another site cannot act on the station. The reads stay open.
//!
//! **Access token.** With [`Hmi::token`] set, a command needs the header
//! `Authorization: Bearer TOKEN` (the scheme in any case; 401 otherwise, nothing queued),
//! checked from the headers before a byte of the body is read (a half-sent body without it
//! is refused at once); the reads stay open, so a display elsewhere on the station's
//! network can watch without being able to act. The page takes the token from its address
//! once (`http://HOST:PORT/#token=TOKEN`, the form a kiosk browser is started with), keeps
//! it in the browser's local storage and removes it from the address bar. The comparison
//! takes the same time for every token of the right length wherever it differs; a token of
//! another length is refused at once, so its length can be learned (not its bytes).
//!
//! Bad requests get a 4xx answer whose `error` says what was wrong and where, an unknown
//! path (404) or a wrong method (405) too.
//! [`serve`] takes its shutdown future like mini-redis's `run`; tests bind port 0.

use axum::Json;
use axum::extract::rejection::{JsonRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, Extension, FromRequest, Query, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use plc::events::{Alarm, Event, EventKind};
use plc::program::Command;
use plc::scan::Status;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// The longest a command's body may take to arrive after its headers: well inside a jog's
/// lease ([`plc::program::COMMAND_JOG_LEASE_MS`], 500 ms), so a jog `on` held up on the way
/// cannot start the baffle long after the panel sent it.
pub const COMMAND_BODY_TIMEOUT: Duration = Duration::from_millis(250);
/// The largest command body taken, bytes (a command is about 40).
pub const COMMAND_BODY_LIMIT: usize = 1024;

/// How many jog presses of each direction the server remembers (with whether each was
/// released): an `on` of a press older than that is taken as a new press. At one press a
/// second, minutes of presses; a request held up in the network is refused long before.
pub const PRESS_MEMORY: usize = 256;

/// The jog presses of one direction.
#[derive(Debug, Default)]
struct JogPresses {
    /// When the last `off` was queued: an id-less `on` whose request began before it is a
    /// renewal the release overtook.
    last_off: Option<Instant>,
    /// Presses by first sight, oldest first, and whether each was released; at most
    /// [`PRESS_MEMORY`].
    presses: VecDeque<(u64, bool)>,
    /// The baffle's position at the latest press's first `on`, for the release's log line.
    pressed_at_mm: Option<f64>,
    /// When the latest id-less `on` began, until an `off`: another within a lease of it is
    /// its renewal (a curl loop holding the jog), not a new press.
    idless_on: Option<Instant>,
}

impl JogPresses {
    fn find(&mut self, press: u64) -> Option<&mut (u64, bool)> {
        self.presses.iter_mut().find(|(p, _)| *p == press)
    }

    fn remember(&mut self, press: u64, released: bool) {
        self.presses.push_back((press, released));
        if self.presses.len() > PRESS_MEMORY {
            self.presses.pop_front();
        }
    }

    /// Whether an `on` of `press` (or an id-less one, whose request began at `began`) may
    /// be queued, and whether it is the press's first (a press seen for the first time is
    /// remembered; an id-less `on` is a first unless another began within a lease before
    /// it, with no `off` between: before, every renewal of a curl loop was logged as a new
    /// press, and the release named the last renewal's position as the press's).
    fn on(&mut self, press: Option<u64>, began: Instant) -> Result<bool, String> {
        match press {
            None if self.last_off.is_some_and(|off| began < off) => {
                Err("jog renewal sent before a release that was queued first: not queued".into())
            }
            None => {
                let lease = Duration::from_secs_f64(plc::program::COMMAND_JOG_LEASE_MS / 1000.0);
                let renewal = self
                    .idless_on
                    .is_some_and(|t| began.saturating_duration_since(t) <= lease);
                self.idless_on = Some(began);
                Ok(!renewal)
            }
            Some(p) => match self.find(p) {
                Some((_, true)) => Err(format!(
                    "jog press {p} was already released: this `on` arrived after its `off` \
                     (held up on the way): not queued"
                )),
                Some(_) => Ok(false),
                None => {
                    self.remember(p, false);
                    Ok(true)
                }
            },
        }
    }

    /// An `off`: releases `press` (remembered released if not yet seen: its first `on` may
    /// still be on the way), or without an id every press seen so far.
    fn off(&mut self, press: Option<u64>) {
        self.last_off = Some(Instant::now());
        self.idless_on = None;
        match press {
            None => self.presses.iter_mut().for_each(|(_, r)| *r = true),
            Some(p) => match self.find(p) {
                Some((_, r)) => *r = true,
                None => self.remember(p, true),
            },
        }
    }
}

/// The jog presses of each direction (up, down).
#[derive(Debug, Default)]
struct Jogs(Mutex<[JogPresses; 2]>);

/// The host names commands are taken under (see [`Hmi::hosts`]), lower case; IP addresses
/// are always.
#[derive(Debug, Clone)]
struct Hosts(Vec<String>);

impl Hosts {
    /// `localhost`, this machine's name (with and without `.local`, and its first label
    /// when it has dots), and the `extra` names.
    fn of_this_machine(extra: &[String]) -> Hosts {
        let mut names = vec!["localhost".to_string()];
        let kernel = ["/proc/sys/kernel/hostname", "/etc/hostname"]
            .iter()
            .find_map(|f| std::fs::read_to_string(f).ok())
            .map(|h| h.trim().trim_end_matches('.').to_ascii_lowercase())
            .filter(|h| !h.is_empty());
        if let Some(h) = kernel {
            if let Some((short, _)) = h.split_once('.') {
                names.push(short.to_string());
            }
            names.push(format!("{h}.local"));
            names.push(h);
        }
        names.extend(
            extra
                .iter()
                .map(|n| n.trim().trim_end_matches('.').to_ascii_lowercase())
                .filter(|n| !n.is_empty()),
        );
        Hosts(names)
    }

    /// Whether `authority` (a `Host` header: name or address, with or without a port) is
    /// one of this station's.
    fn allows(&self, authority: &str) -> bool {
        let host = match authority.strip_prefix('[') {
            // An IPv6 literal, `[::1]:8080`.
            Some(v6) => {
                return v6
                    .split_once(']')
                    .is_some_and(|(a, _)| a.parse::<std::net::Ipv6Addr>().is_ok());
            }
            None => match authority.rsplit_once(':') {
                Some((h, port)) if port.bytes().all(|b| b.is_ascii_digit()) => h,
                _ => authority,
            },
        };
        let host = host.trim_end_matches('.').to_ascii_lowercase();
        host.parse::<std::net::Ipv4Addr>().is_ok() || self.0.contains(&host)
    }
}

/// How many of the latest events the panel can page through.
pub const EVENT_RING: usize = 500;

/// The panel page (inline CSS and script).
pub const PAGE: &str = include_str!("page.html");

/// Errors of the HMI server.
#[derive(Debug, thiserror::Error)]
pub enum HmiError {
    #[error("hmi: serving HTTP: {0}")]
    Serve(#[source] std::io::Error),
}

/// An event with its place in the ring.
#[derive(Debug, Clone, Serialize)]
pub struct Numbered {
    pub seq: u64,
    #[serde(flatten)]
    pub event: Event,
}

#[derive(Debug, Default)]
struct Ring {
    next: u64,
    items: VecDeque<Numbered>,
    /// The detail of each alarm raised and not yet cleared, as its latest `alarm_raised`
    /// gave it (the drive's alarm code): the status shows it beside the alarm.
    details: std::collections::HashMap<Alarm, String>,
}

/// The latest events, numbered from 1, shared between the daemon's event logger (which
/// pushes) and the server (which reads). Cloning shares the ring.
#[derive(Debug, Clone)]
pub struct EventLog {
    /// Names this ring's numbering: the wall clock at its creation, ms since the epoch (an
    /// integer the page's JavaScript holds exactly, unlike nanoseconds beyond 2^53; two
    /// station starts are more than a millisecond apart).
    run: u64,
    ring: Arc<Mutex<Ring>>,
}

impl Default for EventLog {
    fn default() -> Self {
        let run = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64);
        EventLog {
            run,
            ring: Arc::default(),
        }
    }
}

impl EventLog {
    /// The run this ring numbers its events in.
    pub fn run(&self) -> u64 {
        self.run
    }

    /// Appends one event, dropping the oldest beyond [`EVENT_RING`].
    pub fn push(&self, event: Event) {
        let mut r = self.ring.lock().unwrap_or_else(|p| p.into_inner());
        match &event.kind {
            EventKind::AlarmRaised { alarm, detail } => {
                r.details.insert(*alarm, detail.clone());
            }
            EventKind::AlarmCleared { alarm } => {
                r.details.remove(alarm);
            }
            _ => {}
        }
        r.next += 1;
        let seq = r.next;
        r.items.push_back(Numbered { seq, event });
        if r.items.len() > EVENT_RING {
            r.items.pop_front();
        }
    }

    /// The detail `alarm` was last raised with, while it is not cleared.
    pub fn detail(&self, alarm: Alarm) -> Option<String> {
        let r = self.ring.lock().unwrap_or_else(|p| p.into_inner());
        r.details.get(&alarm).cloned()
    }

    /// The events numbered above `since`, oldest first, and the number of the newest.
    pub fn since(&self, since: u64) -> (Vec<Numbered>, u64) {
        let r = self.ring.lock().unwrap_or_else(|p| p.into_inner());
        let items = r.items.iter().filter(|n| n.seq > since).cloned().collect();
        (items, r.next)
    }
}

/// Ledger reports the panel shows. The daemon provides them, so the panel knows nothing of
/// the ledger; they are called off the async threads (`spawn_blocking`).
pub trait Reports: Send + Sync + std::fmt::Debug {
    /// Today's intake per animal against its allowance, as JSON rows.
    fn intake_today(&self) -> Result<serde_json::Value, String>;
}

/// What the server needs from a running station.
#[derive(Debug, Clone)]
pub struct Hmi {
    /// The station's name, shown on the panel.
    pub station: String,
    /// The scan's status snapshots.
    pub status: watch::Receiver<Status>,
    /// The PLC's command queue.
    pub commands: mpsc::Sender<Command>,
    /// The latest events.
    pub events: EventLog,
    /// The ledger's reports (`None`: the station keeps none).
    pub reports: Option<Arc<dyn Reports>>,
    /// The access token that commands must carry (`None`: commands are open to whoever
    /// reaches the port).
    pub token: Option<String>,
    /// Host names commands are also taken under, besides IP addresses, `localhost` and
    /// this machine's name: a DNS alias of the station, or the name a proxy in front of it
    /// passes on (the station file's `[hmi] hosts`).
    pub hosts: Vec<String>,
    /// The station's time zone (IANA name, the ledger's `time_zone`): the page shows times
    /// in it, 24 h, whatever zone the panel PC is set to (`None`: the browser's own).
    pub time_zone: Option<String>,
}

/// One raised alarm as the panel shows it.
#[derive(Debug, Serialize)]
struct AlarmView {
    alarm: Alarm,
    /// Stays raised after its cause clears until a reset.
    latched: bool,
    /// What it was raised with ("servo drive alarm code 33"); null if its event is gone.
    detail: Option<String>,
    /// What to do about it ([`Alarm::remedy`]).
    remedy: &'static str,
}

#[derive(Debug, Serialize)]
struct StatusView {
    station: String,
    state: String,
    alarms: Vec<AlarmView>,
    inhibited: bool,
    /// None (null) while the drive is not answering or not referenced.
    baffle_mm: Option<f64>,
    counters: plc::program::Counters,
    feed_id: Option<u64>,
    /// The feed in progress's estimate so far, g; null without one.
    feed_estimated_g: Option<f64>,
    /// The baffle may stand open, and what moved it; null once it is read closed.
    baffle_unconfirmed: Option<&'static str>,
    /// Latched alarms stand and their causes are gone: a reset clears them.
    reset_ready: bool,
    /// Commands need the access token ([`Hmi::token`] is set).
    token_required: bool,
    /// The station's time zone ([`Hmi::time_zone`]).
    time_zone: Option<String>,
}

#[derive(Debug, Serialize)]
struct EventsView {
    run: u64,
    next: u64,
    /// The client named another run: `events` is the whole ring, not what followed `since`.
    restarted: bool,
    events: Vec<Numbered>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EventsQuery {
    #[serde(default)]
    since: u64,
    /// The run the client's `since` counts in.
    run: Option<u64>,
}

#[derive(Debug, Serialize)]
struct Accepted {
    accepted: Command,
    /// The jog press the command belongs to, as sent.
    #[serde(skip_serializing_if = "Option::is_none")]
    press: Option<u64>,
}

/// A 4xx/5xx answer with a JSON `error`.
#[derive(Debug)]
struct ApiError(StatusCode, String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        #[derive(Serialize)]
        struct Body {
            error: String,
        }
        let mut r = (self.0, Json(Body { error: self.1 })).into_response();
        if self.0 == StatusCode::UNAUTHORIZED {
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
        }
        r
    }
}

/// The routes, for [`serve`] or for a caller's own server.
pub fn router(hmi: Hmi) -> axum::Router {
    axum::Router::new()
        .route("/", get(page))
        .route("/api/status", get(status))
        .route("/api/events", get(events))
        .route("/api/intake", get(intake))
        .route(
            "/api/command",
            post(command).layer(DefaultBodyLimit::max(COMMAND_BODY_LIMIT)),
        )
        .fallback(no_such_path)
        .method_not_allowed_fallback(wrong_method)
        .layer(Extension(Arc::new(Jogs::default())))
        .layer(Extension(Arc::new(Hosts::of_this_machine(&hmi.hosts))))
        .with_state(Arc::new(hmi))
}

/// Serves the panel on `listener` until `shutdown` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    hmi: Hmi,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), HmiError> {
    axum::serve(listener, router(hmi))
        .with_graceful_shutdown(shutdown)
        .await
        .map_err(HmiError::Serve)
}

/// A command body's top-level JSON object, refusing a key given twice (serde_json keeps the
/// last of them: `{"command":"jog_up","on":true,"command":"reset"}` would be a reset, and
/// what the panel meant is not knowable). Values below the top level are plain JSON: no
/// command has a nested field.
struct UniqueKeys(serde_json::Map<String, serde_json::Value>);

impl<'de> Deserialize<'de> for UniqueKeys {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = UniqueKeys;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut m: A,
            ) -> Result<UniqueKeys, A::Error> {
                let mut out = serde_json::Map::new();
                while let Some((k, v)) = m.next_entry::<String, serde_json::Value>()? {
                    if out.contains_key(&k) {
                        return Err(serde::de::Error::custom(format!("field `{k}` given twice")));
                    }
                    out.insert(k, v);
                }
                Ok(UniqueKeys(out))
            }
        }
        d.deserialize_map(Visit)
    }
}

/// A command from its JSON object, refusing a field the command does not have (serde's
/// `deny_unknown_fields` does not reach the unit variants of an internally tagged enum:
/// `{"command":"reset","on":false}` would be taken for a reset). The command's own fields
/// are those it serializes back to, so the rule follows `Command` as it grows.
/// The commands the panel takes, for the error of one it does not know (serde's list
/// named the daemon's own commands too, which the panel refuses).
const PANEL_COMMANDS: &str = "`reset`, `inhibit` (with `on`), and `jog_up` and `jog_down` \
                              (with `on`, and the page's `press`)";

/// A command in the log's words (its Debug form, `Inhibit { on: true }`, was logged).
fn words(c: &Command) -> &'static str {
    match c {
        Command::Reset => "reset",
        Command::Inhibit { on: true } => "pause feeding",
        Command::Inhibit { on: false } => "resume feeding",
        Command::JogUp { .. } => "jog up",
        Command::JogDown { .. } => "jog down",
        Command::Shutdown => "shutdown",
        Command::IoEnded { .. } => "io ended",
        Command::StopNow => "stop now",
    }
}

fn parse_command(v: serde_json::Value) -> Result<Command, String> {
    let c: Command = serde_json::from_value(v.clone()).map_err(|e| {
        let e = e.to_string();
        match v.get("command") {
            Some(name) if e.starts_with("unknown variant") => {
                format!("unknown command {name}: the panel's commands are {PANEL_COMMANDS}")
            }
            _ => e,
        }
    })?;
    let own = serde_json::to_value(&c).map_err(|e| e.to_string())?;
    let own: Vec<&str> = own
        .as_object()
        .map(|o| o.keys().map(String::as_str).collect())
        .unwrap_or_default();
    if let Some(extra) = v
        .as_object()
        .and_then(|o| o.keys().find(|k| !own.contains(&k.as_str())))
    {
        let name = v.get("command").and_then(|n| n.as_str()).unwrap_or("?");
        let fields: Vec<String> = own
            .iter()
            .filter(|k| **k != "command")
            .map(|k| format!("`{k}`"))
            .collect();
        let takes = match fields.is_empty() {
            true => "no field besides `command`".to_string(),
            false => format!("only {} besides `command`", fields.join(", ")),
        };
        return Err(format!(
            "field `{extra}` is not one of `{name}`'s: it takes {takes}"
        ));
    }
    Ok(c)
}

async fn no_such_path(method: axum::http::Method, uri: axum::http::Uri) -> ApiError {
    ApiError(
        StatusCode::NOT_FOUND,
        format!(
            "no {method} {}: the panel serves GET /, GET /api/status, GET /api/events, \
             GET /api/intake and POST /api/command",
            uri.path()
        ),
    )
}

async fn wrong_method(method: axum::http::Method, uri: axum::http::Uri) -> ApiError {
    let allowed = if uri.path() == "/api/command" {
        "POST"
    } else {
        "GET"
    };
    ApiError(
        StatusCode::METHOD_NOT_ALLOWED,
        format!("{method} {}: only {allowed} is served there", uri.path()),
    )
}

async fn page() -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        PAGE,
    )
}

async fn status(State(hmi): State<Arc<Hmi>>) -> Result<Json<StatusView>, ApiError> {
    // A scan that has ended left its last snapshot behind: that is no current state.
    if hmi.status.has_changed().is_err() {
        return Err(ApiError(
            StatusCode::SERVICE_UNAVAILABLE,
            "the PLC scan is not running: state unknown".into(),
        ));
    }
    let s = hmi.status.borrow().clone();
    Ok(Json(StatusView {
        station: hmi.station.clone(),
        state: s.state,
        alarms: s
            .alarms
            .into_iter()
            .map(|alarm| AlarmView {
                alarm,
                latched: alarm.latched(),
                detail: hmi.events.detail(alarm),
                remedy: alarm.remedy(),
            })
            .collect(),
        inhibited: s.inhibited,
        baffle_mm: s.baffle_mm,
        counters: s.counters,
        feed_id: s.feed_id,
        feed_estimated_g: s.feed_estimated_g,
        baffle_unconfirmed: s.baffle_unconfirmed,
        reset_ready: s.reset_ready,
        token_required: hmi.token.is_some(),
        time_zone: hmi.time_zone.clone(),
    }))
}

async fn events(
    State(hmi): State<Arc<Hmi>>,
    q: Result<Query<EventsQuery>, QueryRejection>,
) -> Result<Json<EventsView>, ApiError> {
    let Query(q) = q.map_err(|e| {
        ApiError(
            StatusCode::BAD_REQUEST,
            format!("query of /api/events: {}", e.body_text()),
        )
    })?;
    let run = hmi.events.run();
    let restarted = q.run.is_some_and(|r| r != run);
    let (events, next) = hmi.events.since(if restarted { 0 } else { q.since });
    Ok(Json(EventsView {
        run,
        next,
        restarted,
        events,
    }))
}

#[derive(Debug, Serialize)]
struct IntakeView {
    rows: serde_json::Value,
}

async fn intake(State(hmi): State<Arc<Hmi>>) -> Result<Json<IntakeView>, ApiError> {
    let Some(reports) = hmi.reports.clone() else {
        return Err(ApiError(
            StatusCode::NOT_FOUND,
            "this station keeps no ledger reports (station.ledger is not \"sqlite\")".into(),
        ));
    };
    let rows = tokio::task::spawn_blocking(move || reports.intake_today())
        .await
        .map_err(|e| e.to_string())
        .and_then(|r| r)
        .map_err(|e| {
            ApiError(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("intake report: {e}"),
            )
        })?;
    Ok(Json(IntakeView { rows }))
}

/// Refuses a command under a host name that is not the station's, or from a page of
/// another origin: a browser that loaded a page from `attacker.example`, whose name then
/// resolves to the station (DNS rebinding), sends `Host: attacker.example`; a page of
/// another site posting to the station's address sends its own `Origin`.
fn same_origin(hosts: &Hosts, request: &Request) -> Result<(), ApiError> {
    let headers = request.headers();
    let host = headers
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| request.uri().authority().map(|a| a.to_string()));
    let Some(host) = host else {
        return Err(ApiError(
            StatusCode::FORBIDDEN,
            "a command needs a Host header: not queued".into(),
        ));
    };
    if !hosts.allows(&host) {
        return Err(ApiError(
            StatusCode::FORBIDDEN,
            format!(
                "Host `{host}` is not this station's: commands are taken under its IP address, \
                 `localhost`, its host name ({}) or a name in the station file's `[hmi] hosts`; \
                 not queued",
                hosts.0.join(", ")
            ),
        ));
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        let own = origin
            .split_once("://")
            .is_some_and(|(_, authority)| authority.eq_ignore_ascii_case(&host));
        if !own {
            return Err(ApiError(
                StatusCode::FORBIDDEN,
                format!(
                    "command from a page of another origin (`{origin}`, not this station's \
                     `{host}`): not queued"
                ),
            ));
        }
    }
    Ok(())
}

/// Refuses a command without the panel's token (when it has one). The scheme is matched in
/// any case (RFC 9110: `bearer` is `Bearer`).
fn authorise(hmi: &Hmi, headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(want) = hmi.token.as_deref() else {
        return Ok(());
    };
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, token)| token.trim_start_matches(' '));
    let ok = given.is_some_and(|g| {
        use subtle::ConstantTimeEq;
        bool::from(g.as_bytes().ct_eq(want.as_bytes()))
    });
    if ok {
        return Ok(());
    }
    Err(ApiError(
        StatusCode::UNAUTHORIZED,
        match given {
            None => "this panel has no access token: open it with the link from the station's \
                     setup (…/#token=…); for a script, the header `Authorization: Bearer TOKEN`"
                .into(),
            Some(_) => "wrong access token: command not queued".into(),
        },
    ))
}

/// `POST /api/command`. The request is taken whole, unread, so the token is checked from
/// its headers before a byte of the body is read: a client without the token gets its 401
/// at once and cannot hold the server with a half-sent body (a `Json` extractor would
/// buffer and parse the body, up to the 2 MB limit, before the handler ran). Only then is
/// the body read and parsed, by the same `Json` extractor and with its messages.
async fn command(
    State(hmi): State<Arc<Hmi>>,
    Extension(jogs): Extension<Arc<Jogs>>,
    Extension(hosts): Extension<Arc<Hosts>>,
    request: Request,
) -> Result<(StatusCode, Json<Accepted>), ApiError> {
    let began = Instant::now();
    if let Err(e) = same_origin(&hosts, &request).and_then(|()| authorise(&hmi, request.headers()))
    {
        tracing::warn!(error = %e.1, "hmi command refused");
        return Err(e);
    }
    let body = tokio::time::timeout(
        COMMAND_BODY_TIMEOUT,
        Json::<UniqueKeys>::from_request(request, &()),
    )
    .await
    .map_err(|_| {
        ApiError(
            StatusCode::REQUEST_TIMEOUT,
            format!(
                "body of /api/command not complete {} ms after its headers: not queued \
                     (a jog held up on the way must not start the baffle late)",
                COMMAND_BODY_TIMEOUT.as_millis()
            ),
        )
    })?;
    let Json(mut v) = body.map_err(|e: JsonRejection| {
        // 415 without the JSON content type and 413 past the size limit, as the rejection
        // says; any body that is not JSON is a 400.
        let code = match e.status() {
            c @ (StatusCode::UNSUPPORTED_MEDIA_TYPE | StatusCode::PAYLOAD_TOO_LARGE) => c,
            _ => StatusCode::BAD_REQUEST,
        };
        ApiError(code, format!("body of /api/command: {}", e.body_text()))
    })?;
    let bad = |e: String| {
        ApiError(
            StatusCode::BAD_REQUEST,
            format!("body of /api/command: {e}"),
        )
    };
    // The jog press is the panel's, not the PLC's: taken off before the command is parsed.
    let press = v.0.remove("press");
    let c = parse_command(serde_json::Value::Object(v.0)).map_err(bad)?;
    let press = match (press, &c) {
        (None, _) => None,
        (Some(p), Command::JogUp { .. } | Command::JogDown { .. }) => {
            Some(p.as_u64().ok_or_else(|| {
                bad(format!(
                    "field `press` must be a whole number from 0 (the jog press's id), not {p}"
                ))
            })?)
        }
        (Some(_), _) => {
            return Err(bad(
                "field `press` is only for jog_up and jog_down (the jog press's id)".into(),
            ));
        }
    };
    if c == Command::Shutdown {
        return Err(ApiError(
            StatusCode::FORBIDDEN,
            "the panel cannot stop the controller; stop the service instead".into(),
        ));
    }
    if matches!(c, Command::IoEnded { .. }) {
        return Err(ApiError(
            StatusCode::FORBIDDEN,
            "io_ended is the daemon's own command (its devices ended), not the panel's".into(),
        ));
    }
    if c == Command::StopNow {
        return Err(ApiError(
            StatusCode::FORBIDDEN,
            "stop_now is the daemon's own command (its shutdown time-out), not the panel's".into(),
        ));
    }
    // A jog `on` that arrives after the release of its press (a renewal or a first `on`
    // held up in the network) would restart the jog after the operator let go. Checked,
    // queued and recorded under one lock, so requests running side by side keep the order.
    let jog = match c {
        Command::JogUp { on } => Some((0, on)),
        Command::JogDown { on } => Some((1, on)),
        _ => None,
    };
    let mut presses = jogs.0.lock().unwrap_or_else(|e| e.into_inner());
    // A jog's renewals (every 150 ms while held) go to DEBUG; its press and its release
    // are logged once each at INFO.
    let (baffle_mm, maintenance) = {
        let st = hmi.status.borrow();
        (st.baffle_mm, st.state == "manual")
    };
    let mut pressed_at_mm = None;
    let renewal = match jog {
        Some((dir, true)) => {
            let first = presses[dir]
                .on(press, began)
                .map_err(|e| ApiError(StatusCode::CONFLICT, e))?;
            if first {
                presses[dir].pressed_at_mm = baffle_mm;
            }
            !first
        }
        Some((dir, false)) => {
            presses[dir].off(press);
            pressed_at_mm = presses[dir].pressed_at_mm.take();
            false
        }
        None => false,
    };
    hmi.commands.send(c.clone()).map_err(|_| {
        ApiError(
            StatusCode::SERVICE_UNAVAILABLE,
            "the PLC scan is not running: command not queued".into(),
        )
    })?;
    drop(presses);
    let mm = |v: Option<f64>| v.map(|mm| format!("{mm:.1}"));
    match jog {
        Some(_) if renewal => tracing::debug!(command = words(&c), press, "hmi jog renewed"),
        Some((_, true)) if maintenance => {
            tracing::info!(
                command = words(&c),
                baffle_mm = mm(baffle_mm),
                press,
                "hmi jog pressed"
            )
        }
        // Queued all the same (the state read here may be a scan old), but the program
        // jogs only in maintenance, and the log says so rather than a press that moves
        // nothing.
        Some((_, true)) => tracing::info!(
            command = words(&c),
            baffle_mm = mm(baffle_mm),
            press,
            "hmi jog pressed outside maintenance: the baffle does not move until the selector \
             is out of automatic"
        ),
        // Where the baffle was at the press and is now (it may still be stopping).
        Some((_, false)) => tracing::info!(
            command = words(&c),
            from_mm = mm(pressed_at_mm),
            baffle_mm = mm(baffle_mm),
            press,
            "hmi jog released"
        ),
        None => tracing::info!(command = words(&c), press, "hmi command queued"),
    }
    Ok((StatusCode::ACCEPTED, Json(Accepted { accepted: c, press })))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An id-less `on` within a lease of the one before is its renewal; after an `off`, or
    /// after a lease without one (the jog ended by itself), it is a new press. An `on` that
    /// began before a queued `off` is refused.
    #[test]
    fn an_id_less_jog_is_one_press_while_renewed_within_its_lease() {
        let mut j = JogPresses::default();
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        assert_eq!(j.on(None, t0), Ok(true));
        assert_eq!(j.on(None, t0 + ms(150)), Ok(false));
        assert_eq!(j.on(None, t0 + ms(300)), Ok(false));
        assert_eq!(
            j.on(None, t0 + ms(1000)),
            Ok(true),
            "a lease after the last"
        );
        j.off(None);
        let after = Instant::now();
        assert!(j.on(None, after - ms(1)).is_err(), "begun before the off");
        assert_eq!(
            j.on(None, after + ms(10)),
            Ok(true),
            "a new press after the off"
        );
    }
}
