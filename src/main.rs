//! The `feedstation` command: run the station, its benchmarks and tools.

use anyhow::Context;
use clap::{Parser, Subcommand};
use feedstation::config;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "feedstation",
    version,
    about = "Controller for automated pellet-feeding stations for sheep"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run the station (default: the embedded simulated station of config/sim.toml).
    Run {
        /// Station configuration file.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Stop after this many seconds (default: until SIGINT or SIGTERM).
        #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_hyphen_values = true)]
        duration: Option<Duration>,
        /// Write a time-stamped trace of the I/O image to this file.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Serve the touch panel (web page and JSON endpoint) on this address, e.g.
        /// 127.0.0.1:8080 (overrides the file's `[hmi] listen`; port 0: any free port).
        #[arg(long, value_name = "IP:PORT", value_parser = config::parse_listen)]
        hmi: Option<std::net::SocketAddr>,
    },
    /// Check a configuration file and print every problem.
    Check {
        /// Station configuration file (default: the embedded simulated station).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Replay a trace recorded with `run --record`: the program, fed the recorded inputs at
    /// the recorded scan times, must issue the recorded servo commands at the same times
    /// (it fails, exit status 1, naming the first difference if it does not; 2: the trace
    /// could not be read or replayed).
    Replay {
        /// The trace file (JSON lines).
        file: PathBuf,
    },
    /// Reports from the ledger (SQLite): feeds, intake against allowance, accuracy.
    Report {
        /// Station configuration file whose ledger to read (default: the simulated station).
        #[arg(long, global = true)]
        config: Option<PathBuf>,
        #[command(flatten)]
        report: ledger::cli::ReportArgs,
    },
    /// The ledger's tools: feeds dated after the clock (recorded while it was ahead) and
    /// their recorded correction (`future`, `retime`, `undo`, `corrections`).
    Ledger {
        /// `--config FILE` is among these: the tools repeat it in the commands they suggest.
        #[command(flatten)]
        ledger: ledger::cli::LedgerArgs,
    },
    /// Serve the simulated reader, servo drive and I/O module over Modbus (RTU or TCP),
    /// backed by the simulated plant of the station file.
    Simulate(fieldbus::cli::SimulateArgs),
    /// The discrete element engine: rate tables, the LIGGGHTS benchmark, single cases.
    Dem(Box<dem::cli::DemArgs>),
    /// Analyse bench trials: where the feed model is wrong, why, and the gain of the fix.
    Analyze(validation::cli::AnalyzeArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        which: BenchCmd,
    },
}

#[derive(Subcommand, Debug)]
enum BenchCmd {
    /// Dosing accuracy of every controller mode on a plant that disagrees with the model.
    Accuracy {
        /// Only this mode (naive, timed, learning, gravimetric); default all.
        #[arg(long)]
        mode: Option<String>,
        /// Feeds per roster animal, each its own target mass (at least 1); the run goes on
        /// until every animal has them.
        #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..))]
        feeds: u64,
        #[arg(long)]
        json: bool,
        /// Station file of the plant (default: the embedded config/bench-accuracy.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Also write every feed (mode, order, target, dispensed, error, hopper) to this CSV.
        #[arg(long)]
        feeds_csv: Option<PathBuf>,
        /// Then repeat the run on these plant seeds and print each mode's figure after the
        /// first ten feeds per seed and its median (how much of a result is the seed's luck).
        #[arg(long, value_delimiter = ',')]
        seeds: Option<Vec<u64>>,
        /// Run the plant's load cell at this conversion rate, Hz (default: the plant file's
        /// `load_cell_rate_hz`; 80 is a common weighing amplifier's).
        #[arg(long, value_parser = load_cell_hz)]
        load_cell_hz: Option<f64>,
    },
    /// Scan lateness of the station program on the simulated plant vs a bare sleep loop.
    Scan {
        #[arg(long, default_value = "10", value_parser = seconds, allow_hyphen_values = true)]
        seconds: Duration,
        #[arg(long)]
        json: bool,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Then run the station again with its touch panel served and this many clients
        /// polling it as the page does (status and events).
        #[arg(long, default_value_t = 0)]
        panel_clients: usize,
        /// The panel clients' poll interval, ms (the page's is 250; 0: as fast as they can).
        #[arg(long, default_value_t = 250.0, value_parser = millis)]
        panel_interval_ms: f64,
    },
}

use fieldbus::cli::seconds;

/// A conversion rate on the command line: a positive finite number of Hz.
fn load_cell_hz(text: &str) -> Result<f64, String> {
    feedstation::bench::load_cell_hz(text)
}

/// A number of milliseconds on the command line: finite and not negative (`inf` panicked
/// where the poll interval was made), at most what a `Duration` holds.
fn millis(text: &str) -> Result<f64, String> {
    fieldbus::cli::duration_in(text, "milliseconds", 1000.0).map(|(v, _)| v)
}

fn load(path: Option<&PathBuf>) -> anyhow::Result<(config::Loaded, String)> {
    match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let l = config::parse(&text, &p.display().to_string(), p.parent())
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok((l, text))
        }
        None => Ok((
            config::embedded_sim().map_err(|e| anyhow::anyhow!("{e}"))?,
            config::SIM_TOML.to_string(),
        )),
    }
}

/// The signals that stop the station in order (the baffle closed, the feed recorded, the
/// drive disabled): SIGTERM (systemd, `kill`), SIGINT (Ctrl-C), SIGHUP (the terminal or SSH
/// session it was started from went away) and SIGQUIT (Ctrl-\). Left at their default
/// action, the last two killed the process mid-feed with the drive enabled and the baffle
/// open. The handlers are installed here, before the station starts, not when the returned
/// future is first polled. With `keep_running_on_tstp` (the station, not the simulator)
/// SIGTSTP (Ctrl-Z) is caught and ignored: its default action suspended the process
/// mid-feed, the drive holding the baffle open.
fn shutdown_signal(
    rt: &tokio::runtime::Runtime,
    keep_running_on_tstp: bool,
) -> anyhow::Result<impl Future<Output = ()> + use<>> {
    let _in_runtime = rt.enter();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let install = |kind: SignalKind, name: &str| {
            signal(kind).with_context(|| format!("installing the {name} handler"))
        };
        let mut term = install(SignalKind::terminate(), "SIGTERM")?;
        let mut int = install(SignalKind::interrupt(), "SIGINT")?;
        let mut hup = install(SignalKind::hangup(), "SIGHUP")?;
        let mut quit = install(SignalKind::quit(), "SIGQUIT")?;
        // Ctrl-Z: a stopped controller leaves the drive where its last command put it (the
        // baffle open, the pellets flowing) until `fg`. Not taken: the station runs on.
        if keep_running_on_tstp {
            let mut tstp = install(SignalKind::from_raw(libc::SIGTSTP), "SIGTSTP")?;
            rt.spawn(async move {
                while tstp.recv().await.is_some() {
                    tracing::warn!(
                        "SIGTSTP (Ctrl-Z) ignored: a suspended station could leave the baffle \
                         open; Ctrl-C stops it in order"
                    );
                }
            });
        }
        Ok(async move {
            let name = tokio::select! {
                _ = term.recv() => "SIGTERM",
                _ = int.recv() => "SIGINT",
                _ = hup.recv() => "SIGHUP",
                _ = quit.recv() => "SIGQUIT",
            };
            tracing::info!("{name} received: stopping");
        })
    }
    #[cfg(not(unix))]
    {
        let _ = keep_running_on_tstp;
        let ctrl_c = tokio::signal::ctrl_c();
        Ok(async move {
            let _ = ctrl_c.await;
        })
    }
}

/// Whether a command failed because the reader of its output went away: an I/O error of
/// kind `BrokenPipe` anywhere in the error's chain (the ledger's and the analysis' output
/// errors keep theirs as their source).
fn reader_gone(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    // The hook lives in dem::cli, the one command-line module both binaries link.
    dem::cli::quiet_broken_pipe();
    let cli = Cli::parse();
    match real_main(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // The reader of the output went away (`report feeds | head`): quietly, as the
        // panic hook above does for `println!`.
        Err(e) if reader_gone(&e) => std::process::ExitCode::from(141),
        Err(e) => {
            eprintln!("error: {}", report(&e));
            // A replay that ran and differs is 1; every other failure (a file that cannot be
            // read, a bad configuration, a trace that cannot be replayed) is 2.
            std::process::ExitCode::from(if e.is::<ReplayDiffers>() { 1 } else { 2 })
        }
    }
}

/// `replay`: the trace replayed, and its commands differ from the recorded ones.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct ReplayDiffers(String);

/// An error and its causes on one line, each cause once: many of the libraries' errors say
/// their cause in their own message and also give it as their source (thiserror's
/// `#[from]`, a field named `source`), so the whole chain (`{:#}`) said it twice ("...: Address
/// already in use (os error 98): Address already in use (os error 98)"). A cause whose text
/// the message already holds is left out.
fn report(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

/// The SQLite ledger file of a station configuration (`report`, `ledger`). Without
/// `--config` (`given` false) that is the simulated station's, which is said on standard
/// error: on a station PC the technician wants the installed station's file.
fn ledger_path(loaded: &config::Loaded, given: bool) -> anyhow::Result<PathBuf> {
    // The JSON-lines journal feeds fixed rations: no allowances to report, no clock guard
    // reading its times, nothing for the ledger tools to correct.
    if loaded.config.station.ledger == config::LedgerKind::Jsonl {
        anyhow::bail!(
            "{}: station.ledger = \"jsonl\": this station keeps its feeds as JSON lines \
             (feeds.jsonl in its state directory), with no SQLite ledger to report on or \
             correct; station.ledger = \"sqlite\" and a [ledger] section keep one",
            loaded.origin
        );
    }
    let path = loaded
        .config
        .ledger
        .as_ref()
        .map(|l| l.path.clone())
        .ok_or_else(|| anyhow::anyhow!("{}: no [ledger] section", loaded.origin))?;
    if !given {
        eprintln!(
            "note: no --config given: this is the simulated station's ledger ({}); for an \
             installed station give its file, e.g. --config /etc/feedstation/station.toml",
            path.display()
        );
    }
    Ok(path)
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    match cli.command {
        Cmd::Run {
            config,
            duration,
            record,
            hmi,
        } => {
            let (loaded, text) = load(config.as_ref())?;
            let opts = feedstation::daemon::RunOptions {
                duration,
                record,
                config_text: text,
                hmi,
            };
            let stop = shutdown_signal(&rt, true)?;
            let summary = rt.block_on(feedstation::daemon::run(loaded, opts, stop))?;
            // The station has stopped in order (scan, ledger and logger joined): a summary
            // nobody reads any more is no failure of the run (systemd would count one).
            use std::io::Write as _;
            let _ = writeln!(std::io::stdout(), "{summary}");
        }
        Cmd::Report { config, report } => {
            // `accuracy --summary-csv` reads a published table: no ledger to find or name.
            let db = if report.reads_ledger() {
                let (loaded, _) = load(config.as_ref())?;
                ledger_path(&loaded, config.is_some())?
            } else {
                PathBuf::new()
            };
            ledger::cli::run(report, &db)?;
        }
        Cmd::Ledger { ledger } => {
            let config = ledger.config.clone();
            let (loaded, _) = load(config.as_ref())?;
            ledger::cli::run_ledger(ledger, &ledger_path(&loaded, config.is_some())?)?;
        }
        Cmd::Analyze(args) => validation::cli::run(args)?,
        Cmd::Dem(args) => dem::cli::run(*args)?,
        Cmd::Simulate(args) => {
            let (loaded, _) = load(args.config.as_ref())?;
            let bus = loaded.config.bus.clone().unwrap_or_default();
            let plant = loaded.build_plant()?;
            let backend: fieldbus::sim::SharedBackend =
                std::sync::Arc::new(std::sync::Mutex::new(plant));
            let token = tokio_util::sync::CancellationToken::new();
            let stop = token.clone();
            let signalled = shutdown_signal(&rt, false)?;
            rt.block_on(async move {
                tokio::spawn(async move {
                    signalled.await;
                    stop.cancel();
                });
                fieldbus::cli::simulate(args, bus, backend, token).await
            })?;
        }
        Cmd::Replay { file } => {
            let trace = feedstation::trace::Trace::load(&file)?;
            let verdict = feedstation::trace::verify(&trace)?;
            if verdict.first_difference.is_some() {
                return Err(ReplayDiffers(format!("{}: {verdict}", file.display())).into());
            }
            println!(
                "{}: {} records; {verdict}",
                file.display(),
                trace.records.len()
            );
            // Said, not only skipped: the replay covers the trace up to there.
            if let Some(line) = trace.truncated {
                println!(
                    "{}:{line}: the last line was cut short (the station was stopped while \
                     it wrote, a kill or a power cut) and was left out: the replay covers \
                     the lines before it",
                    file.display()
                );
            }
        }
        Cmd::Check { config } => {
            let (loaded, _) = load(config.as_ref())?;
            println!(
                "{}: ok ({} profiles, {} animals)",
                loaded.origin,
                loaded.config.profiles.len(),
                loaded.config.roster.len()
            );
        }
        Cmd::Bench { which } => match which {
            BenchCmd::Accuracy {
                mode,
                feeds,
                json,
                config,
                feeds_csv,
                seeds,
                load_cell_hz,
            } => {
                use plc::config::DosingMode as M;
                let feeds = usize::try_from(feeds).context("--feeds")?;
                let modes = match mode.as_deref() {
                    None => vec![M::Naive, M::Timed, M::Learning, M::Gravimetric],
                    Some(m) => vec![
                        serde_json::from_value::<M>(serde_json::Value::String(m.into()))
                            .with_context(|| format!("unknown mode {m:?}"))?,
                    ],
                };
                let base = match config.as_ref() {
                    Some(p) => load(Some(p))?.0,
                    None => config::parse(
                        feedstation::bench::ACCURACY_TOML,
                        "<embedded config/bench-accuracy.toml>",
                        None,
                    )
                    .map_err(|e| anyhow::anyhow!("{e}"))?,
                };
                let mut base = base;
                if let Some(hz) = load_cell_hz {
                    base.config.plant.load_cell_rate_hz = hz;
                }
                let r = feedstation::bench::accuracy(&base, &modes, feeds)?;
                if let Some(path) = &feeds_csv {
                    std::fs::write(path, r.records_csv())
                        .with_context(|| format!("writing {}", path.display()))?;
                }
                // Each mode's figure after the first ten feeds on each of the given seeds
                // (NaN: a seed without figures after the first ten).
                let mut per_mode: Vec<(String, Vec<f64>)> = Vec::new();
                for &seed in seeds.iter().flatten() {
                    let mut b = base.clone();
                    b.config.plant.seed = seed;
                    let r = feedstation::bench::accuracy(&b, &modes, feeds)?;
                    for m in &r.modes {
                        let v = m
                            .after_first_ten
                            .as_ref()
                            .map_or(f64::NAN, |a| a.mean_abs_error_pct);
                        match per_mode.iter_mut().find(|(n, _)| *n == m.mode) {
                            Some((_, vs)) => vs.push(v),
                            None => per_mode.push((m.mode.clone(), vec![v])),
                        }
                    }
                }
                if json {
                    // One document: the seeds' figures in it (they followed it as text).
                    let mut doc = serde_json::to_value(&r)?;
                    if let Some(seeds) = &seeds {
                        let figure = |v: f64| (!v.is_nan()).then_some(v);
                        let modes: Vec<serde_json::Value> = per_mode
                            .iter()
                            .map(|(mode, vs)| {
                                serde_json::json!({
                                    "mode": mode,
                                    "after_first_ten_pct":
                                        vs.iter().map(|v| figure(*v)).collect::<Vec<_>>(),
                                    "median_pct": feedstation::bench::median(vs),
                                })
                            })
                            .collect();
                        doc["seeds"] = serde_json::json!({
                            "plant_seeds": seeds,
                            "modes": modes,
                        });
                    }
                    println!("{}", serde_json::to_string_pretty(&doc)?);
                } else {
                    let plant = config.as_ref().map_or_else(
                        || "config/bench-accuracy.toml".to_string(),
                        |p| p.display().to_string(),
                    );
                    println!(
                        "plant {plant} (seed {}, load cell {} Hz), {} feeds per target; \
                         mass = the plant's true dispensed mass",
                        r.plant_seed, base.config.plant.load_cell_rate_hz, r.feeds_per_target
                    );
                    println!(
                        "{:15} {:>8} {:>6} {:>10} {:>8} {:>9} {:>8}",
                        "mode", "target_g", "feeds", "mean_g", "sd_g", "|err| %", "bias %"
                    );
                    for m in &r.modes {
                        let rows = m.targets.iter().map(|t| (m.mode.clone(), t));
                        let late = m
                            .after_first_ten
                            .iter()
                            .flat_map(|a| a.targets.iter().map(|t| (format!("{} >10", a.mode), t)));
                        for (name, t) in rows.chain(late) {
                            println!(
                                "{:15} {:>8.0} {:>6} {:>10.2} {:>8.2} {:>9.3} {:>8.3}",
                                name,
                                t.target_g,
                                t.feeds,
                                t.mean_g,
                                t.sd_g,
                                t.mean_abs_error_pct,
                                t.bias_pct
                            );
                        }
                        println!(
                            "{:15} {:>8} {:>6} {:>10} {:>8.2} {:>9.3} {:>8.3}",
                            m.mode, "all", m.feeds, "", m.sd_g, m.mean_abs_error_pct, m.bias_pct
                        );
                        match &m.after_first_ten {
                            Some(a) => println!(
                                "{:15} {:>8} {:>6} {:>10} {:>8.2} {:>9.3} {:>8.3}",
                                format!("{} >10", a.mode),
                                "all",
                                a.feeds,
                                "",
                                a.sd_g,
                                a.mean_abs_error_pct,
                                a.bias_pct
                            ),
                            // Ten feeds per target or fewer: nothing after the first ten.
                            None => println!(
                                "{:15} {:>8} {:>6} {:>10} {:>8} {:>9} {:>8}",
                                format!("{} >10", m.mode),
                                "all",
                                0,
                                "",
                                "n/a",
                                "n/a",
                                "n/a"
                            ),
                        }
                    }
                    if let Some(seeds) = &seeds {
                        println!(
                            "mean |err| % after each target's first ten feeds, plant seeds \
                             {seeds:?}:"
                        );
                        // NaN: a seed without figures after the first ten (n/a).
                        let fmt =
                            |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.3}"));
                        for (mode, vs) in &per_mode {
                            let shown: Vec<String> = vs
                                .iter()
                                .map(|v| fmt((!v.is_nan()).then_some(*v)))
                                .collect();
                            let median = fmt(feedstation::bench::median(vs));
                            println!("{mode:15} median {median}  per seed [{}]", shown.join(", "));
                        }
                    }
                }
            }
            BenchCmd::Scan {
                seconds,
                json,
                config,
                panel_clients,
                panel_interval_ms,
            } => {
                let (loaded, _) = load(config.as_ref())?;
                let panel = (panel_clients > 0).then_some(feedstation::bench::PanelPolling {
                    clients: panel_clients,
                    interval_ms: panel_interval_ms,
                });
                let r = rt.block_on(feedstation::bench::scan(
                    loaded,
                    seconds.as_secs_f64(),
                    panel,
                ))?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&r)?);
                } else {
                    let mut rows = vec![("scan", &r.scan), ("baseline", &r.baseline)];
                    if let Some(p) = &r.with_panel {
                        rows.push(("+panel", &p.scan));
                    }
                    for (name, s) in rows {
                        println!(
                            "{name:8} lateness p50 {} us  p99 {} us  p99.9 {} us  max {} us  \
                             cycles {}  overruns {}",
                            s.p50_us, s.p99_us, s.p999_us, s.max_us, s.cycles, s.overruns
                        );
                    }
                    println!(
                        "ratio scan/baseline: p50 {:.2}  p99 {:.2}  ({} s each, {} feeds)",
                        r.scan.p50_us as f64 / r.baseline.p50_us.max(1) as f64,
                        r.scan.p99_us as f64 / r.baseline.p99_us.max(1) as f64,
                        r.seconds,
                        r.feeds_completed
                    );
                    if let Some(p) = &r.with_panel {
                        println!(
                            "with the panel ({} clients every {} ms, {} requests answered, {} \
                             failed): p50 {:.2}  p99 {:.2} of the bare scan's",
                            p.clients,
                            p.interval_ms,
                            p.requests,
                            p.errors,
                            p.scan.p50_us as f64 / r.scan.p50_us.max(1) as f64,
                            p.scan.p99_us as f64 / r.scan.p99_us.max(1) as f64,
                        );
                    }
                }
            }
        },
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::report;

    /// An error that says its source in its message and gives it as its source too.
    #[derive(Debug, thiserror::Error)]
    #[error("serving HTTP: {0}")]
    struct Serve(#[source] std::io::Error);

    #[test]
    fn a_cause_is_said_once_and_a_context_keeps_its_cause() {
        let io = || std::io::Error::new(std::io::ErrorKind::AddrInUse, "address in use");
        let e = anyhow::Error::from(Serve(io()));
        assert_eq!(
            format!("{e:#}"),
            "serving HTTP: address in use: address in use"
        );
        assert_eq!(report(&e), "serving HTTP: address in use");
        let e = anyhow::Error::from(io()).context("listening on :80");
        assert_eq!(report(&e), "listening on :80: address in use");
    }
}
