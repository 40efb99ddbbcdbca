//! `feedstation bench scan`: lateness of the real scan thread running the station program on
//! the simulated plant, against a bare absolute-deadline sleep loop run in the same command,
//! and optionally again with the touch panel served and polled in the same process.

use crate::Error;
use crate::config::Loaded;
use plc::scan::{LoopSummary, run_periodic};
use serde::Serialize;
use std::time::Duration;

/// Both loops' figures, and the station's again under panel load if asked.
#[derive(Debug, Clone, Serialize)]
pub struct ScanBench {
    pub scan: LoopSummary,
    pub baseline: LoopSummary,
    pub seconds: f64,
    pub feeds_completed: u64,
    /// The station run a second time with its touch panel served and polled.
    pub with_panel: Option<PanelLoad>,
}

/// The scan's figures while `clients` pollers read the panel as its page does (status and
/// events, every `interval_ms`; 0: as fast as they can).
#[derive(Debug, Clone, Serialize)]
pub struct PanelLoad {
    pub clients: usize,
    pub interval_ms: f64,
    /// HTTP requests answered with 200 during the run.
    pub requests: u64,
    /// Requests that failed once the panel had answered (the pollers stop 0.3 s before the
    /// station does).
    pub errors: u64,
    pub scan: LoopSummary,
}

/// Panel load for [`scan`]: pollers and their interval.
#[derive(Debug, Clone, Copy)]
pub struct PanelPolling {
    pub clients: usize,
    pub interval_ms: f64,
}

/// One run of the station for `d` with a private ledger (a benchmark never mixes with a
/// station's records), serving the panel on `hmi` if given.
async fn station_run(
    loaded: &Loaded,
    d: Duration,
    hmi: Option<std::net::SocketAddr>,
    tag: &str,
) -> Result<crate::daemon::Summary, Error> {
    let mut loaded = loaded.clone();
    let dir = std::env::temp_dir().join(format!("feedstation-bench-{}-{tag}", std::process::id()));
    loaded.state_dir = dir.clone();
    // The ledger's path was resolved against the station's state directory at load time:
    // move it too, or the benchmark's feeds would go into the station's real ledger.
    if let Some(l) = loaded.config.ledger.as_mut() {
        l.path = bench_ledger_path(&dir, &l.path);
    }
    // The panel only where asked, never the file's own.
    loaded.config.hmi = None;
    // The simulated plant, whatever the file's devices: a bus station's file ran the daemon
    // on its `[bus]`, opening the station's own lines and commanding the real drive.
    loaded.config.station.io = crate::config::IoKind::Sim;
    let opts = crate::daemon::RunOptions {
        duration: Some(d),
        hmi,
        ..Default::default()
    };
    let summary = crate::daemon::run(loaded, opts, std::future::pending()).await;
    let _ = std::fs::remove_dir_all(&dir);
    summary
}

/// The benchmark's ledger in its private directory `dir`, named as the station's `real`.
fn bench_ledger_path(dir: &std::path::Path, real: &std::path::Path) -> std::path::PathBuf {
    dir.join(real.file_name().unwrap_or("ledger.db".as_ref()))
}

/// A poller like the panel page: status, then the events since the last, every
/// `interval`, until `until` (before the station's own end, so that its orderly stop does
/// not count as failures) or `stop`; counts answers once the panel is up.
fn poll_panel(
    base: String,
    interval: Duration,
    until: std::time::Instant,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    ok: std::sync::Arc<std::sync::atomic::AtomicU64>,
    failed: std::sync::Arc<std::sync::atomic::AtomicU64>,
) {
    use std::sync::atomic::Ordering::Relaxed;
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(2)))
        .build()
        .into();
    let (mut up, mut next) = (false, 0u64);
    while !stop.load(Relaxed) && std::time::Instant::now() < until {
        let status = agent.get(&format!("{base}/api/status")).call();
        let events = agent
            .get(&format!("{base}/api/events?since={next}"))
            .call()
            .and_then(|mut r| r.body_mut().read_json::<serde_json::Value>());
        match (status, events) {
            (Ok(_), Ok(v)) => {
                up = true;
                next = v["next"].as_u64().unwrap_or(next);
                ok.fetch_add(2, Relaxed);
            }
            _ if up => {
                failed.fetch_add(1, Relaxed);
            }
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
        std::thread::sleep(interval);
    }
}

/// Runs the baseline loop, then the station, each for `seconds`; then, with `panel`, the
/// station again with its panel polled.
pub async fn scan(
    loaded: Loaded,
    seconds: f64,
    panel: Option<PanelPolling>,
) -> Result<ScanBench, Error> {
    let d = Duration::from_secs_f64(seconds);
    // A run the clock cannot reach the end of (`--seconds 1e19`) panicked in the baseline.
    if std::time::Instant::now().checked_add(d).is_none() {
        return Err(Error::Other(format!(
            "--seconds {seconds}: longer than the monotonic clock can count"
        )));
    }
    let baseline = tokio::task::spawn_blocking(move || {
        let end = std::time::Instant::now() + d;
        run_periodic(Duration::from_millis(1), || std::time::Instant::now() < end).summary()
    })
    .await
    .map_err(|e| Error::Other(format!("baseline loop: {e}")))?;
    let summary = station_run(&loaded, d, None, "bare").await?;
    let with_panel = match panel {
        None => None,
        Some(p) => {
            use std::sync::Arc;
            use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
            // A free port for the panel (bound and released: the daemon binds it again).
            let addr = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .map_err(|source| Error::Io {
                    context: "finding a free port for the panel".into(),
                    source,
                })?;
            let stop = Arc::new(AtomicBool::new(false));
            let (ok, failed) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
            let until = std::time::Instant::now() + d.saturating_sub(Duration::from_millis(300));
            let pollers: Vec<_> = (0..p.clients)
                .map(|_| {
                    let (stop, ok, failed) = (stop.clone(), ok.clone(), failed.clone());
                    let base = format!("http://{addr}");
                    let every = Duration::from_secs_f64(p.interval_ms.max(0.0) / 1e3);
                    std::thread::spawn(move || poll_panel(base, every, until, stop, ok, failed))
                })
                .collect();
            let run = station_run(&loaded, d, Some(addr), "panel").await;
            stop.store(true, Ordering::Relaxed);
            for t in pollers {
                let _ = t.join();
            }
            let run = run?;
            Some(PanelLoad {
                clients: p.clients,
                interval_ms: p.interval_ms,
                requests: ok.load(Ordering::Relaxed),
                errors: failed.load(Ordering::Relaxed),
                scan: run
                    .scan
                    .ok_or_else(|| Error::Other("no scan statistics".into()))?,
            })
        }
    };
    Ok(ScanBench {
        scan: summary
            .scan
            .ok_or_else(|| Error::Other("no scan statistics".into()))?,
        baseline,
        seconds,
        feeds_completed: summary.feeds_completed,
        with_panel,
    })
}

/// `bench accuracy --load-cell-hz`: the plant's load cell conversion rate, a positive finite
/// number of Hz (the plant's own check refuses the rest too, but only once a run starts).
pub fn load_cell_hz(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("must be a positive number of Hz, got {v}")),
        Err(e) => Err(format!("not a number of Hz ({e}): {text:?}")),
    }
}

/// The accuracy benchmark's station: config/bench-accuracy.toml, embedded.
pub const ACCURACY_TOML: &str = include_str!("../config/bench-accuracy.toml");

/// Figures for one target mass (the seed's Table 10 form).
#[derive(Debug, Clone, Serialize)]
pub struct TargetFigures {
    pub target_g: f64,
    pub feeds: usize,
    pub mean_g: f64,
    pub sd_g: f64,
    pub mean_abs_error_pct: f64,
    pub bias_pct: f64,
}

/// Figures for one controller mode.
#[derive(Debug, Clone, Serialize)]
pub struct ModeFigures {
    pub mode: String,
    pub feeds: usize,
    pub mean_abs_error_pct: f64,
    pub bias_pct: f64,
    /// SD of the error over all feeds, g.
    pub sd_g: f64,
    pub targets: Vec<TargetFigures>,
    /// The same figures without each target's first ten feeds (the learning period); none
    /// with ten feeds per target or fewer.
    pub after_first_ten: Option<Box<ModeFigures>>,
}

/// One completed feed of the accuracy benchmark (for `--feeds-csv`).
#[derive(Debug, Clone, Serialize)]
pub struct FeedRecord {
    pub mode: String,
    /// Order of the feed within its mode's run, from 0.
    pub index: usize,
    pub target_g: f64,
    /// The plant's true dispensed mass.
    pub measured_g: f64,
    /// The plant's hopper content when the feed ended, g.
    pub hopper_g: f64,
    /// What the learning did since the previous feed (fill fall found or dropped, refill
    /// seen, measurement rejected), `;`-separated.
    pub learning: String,
    /// Whether the figures count this feed: false once its animal has its
    /// `feeds_per_target` (the run goes on until every animal has).
    pub counted: bool,
}

/// The accuracy benchmark's result.
#[derive(Debug, Clone, Serialize)]
pub struct AccuracyBench {
    pub plant_seed: u64,
    pub feeds_per_target: usize,
    pub modes: Vec<ModeFigures>,
    /// Every feed, in order (not in the JSON summary; `--feeds-csv` writes it).
    #[serde(skip)]
    pub records: Vec<FeedRecord>,
}

impl AccuracyBench {
    /// The per-feed records as CSV (header
    /// `mode,index,target_g,measured_g,error_pct,hopper_g,counted,learning`).
    pub fn records_csv(&self) -> String {
        let mut out =
            String::from("mode,index,target_g,measured_g,error_pct,hopper_g,counted,learning\n");
        for r in &self.records {
            out.push_str(&format!(
                "{},{},{},{:.3},{:.4},{:.1},{},{}\n",
                r.mode,
                r.index,
                r.target_g,
                r.measured_g,
                (r.measured_g - r.target_g) / r.target_g * 100.0,
                r.hopper_g,
                r.counted,
                r.learning
            ));
        }
        out
    }
}

/// The median of the values that are numbers (NaN stands for a seed without the figure).
pub use plc::learning::median;

/// Mean and sample SD (0 for fewer than two values).
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

fn figures(mode: &str, feeds: &[(f64, f64)]) -> ModeFigures {
    let rel: Vec<f64> = feeds.iter().map(|(t, m)| (m - t) / t).collect();
    let errs: Vec<f64> = feeds.iter().map(|(t, m)| m - t).collect();
    let abs_rel: Vec<f64> = rel.iter().map(|r| r.abs()).collect();
    let (_, sd) = mean_sd(&errs);
    let mut targets: Vec<f64> = feeds.iter().map(|f| f.0).collect();
    targets.sort_by(f64::total_cmp);
    targets.dedup();
    let targets = targets
        .into_iter()
        .map(|t| {
            let ms: Vec<f64> = feeds.iter().filter(|f| f.0 == t).map(|f| f.1).collect();
            let (mean, sd) = mean_sd(&ms);
            let abs_rel: Vec<f64> = ms.iter().map(|m| ((m - t) / t).abs()).collect();
            TargetFigures {
                target_g: t,
                feeds: ms.len(),
                mean_g: mean,
                sd_g: sd,
                mean_abs_error_pct: mean_sd(&abs_rel).0 * 100.0,
                bias_pct: (mean - t) / t * 100.0,
            }
        })
        .collect();
    ModeFigures {
        mode: mode.into(),
        feeds: feeds.len(),
        mean_abs_error_pct: mean_sd(&abs_rel).0 * 100.0,
        bias_pct: mean_sd(&rel).0 * 100.0,
        sd_g: sd,
        targets,
        after_first_ten: None,
    }
}

/// Runs feeds in virtual time for each mode, on the same plant seed, until every roster animal
/// (each with its target mass) has `feeds_per_target` completed feeds; the mass of each feed is
/// the plant's true dispensed mass. The animals come round robin, but a visit can pass unfed
/// (the bin empty and waiting for its refill), so an animal can reach its count before another:
/// its later feeds still run (they draw on the hopper like any other) but are not counted
/// (`FeedRecord::counted`).
pub fn accuracy(
    base: &crate::config::Loaded,
    modes: &[plc::config::DosingMode],
    feeds_per_target: usize,
) -> Result<AccuracyBench, Error> {
    // The figures are per target mass and the count per animal: two animals of one ration
    // would pool into one row of twice the count, its "after the first ten" not each
    // animal's.
    let roster = &base.config.roster;
    for (i, a) in roster.iter().enumerate() {
        if let Some(b) = roster[..i].iter().find(|b| b.ration_g == a.ration_g) {
            return Err(Error::Other(format!(
                "{}: bench accuracy gives figures per target mass, and animals {} (tag {}) \
                 and {} (tag {}) both have ration_g = {}: give each roster animal its own \
                 ration",
                base.origin, b.name, b.tag, a.name, a.tag, a.ration_g
            )));
        }
    }
    let animals: Vec<u64> = roster.iter().map(|a| a.tag).collect();
    let mut out = Vec::new();
    let mut records = Vec::new();
    for &mode in modes {
        let name = format!("{mode:?}").to_lowercase();
        let mut l = base.clone();
        l.config.feed.mode = mode;
        let mut s = crate::sim::Lockstep::new(&l)?;
        // The counted feeds, (target, measured), in order, and how many each animal has.
        let mut feeds: Vec<(f64, f64)> = Vec::new();
        let mut counts: Vec<usize> = vec![0; animals.len()];
        let mut run_feeds = 0;
        let mut seen = 0;
        let mut events_seen = 0;
        let short = |counts: &[usize]| counts.iter().any(|&c| c < feeds_per_target);
        // Each visit takes about 7 s of virtual time; allow three times that.
        let limit_s = (feeds_per_target * animals.len()) as f64 * 21.0 + 60.0;
        while short(&counts) && s.t_ms < limit_s * 1000.0 {
            s.step();
            if s.results.len() > seen {
                seen = s.results.len();
                let r = s.results.last().expect("a result");
                let (tag, intent_target) = s
                    .events
                    .iter()
                    .rev()
                    .find_map(|e| match &e.kind {
                        plc::events::EventKind::FeedEnded {
                            feed_id,
                            tag,
                            target_g,
                            ..
                        } if *feed_id == r.feed_id => Some((*tag, *target_g)),
                        _ => None,
                    })
                    .unwrap_or((0, 0.0));
                if r.outcome == plc::events::FeedOutcome::Completed
                    && let Some(&m) = s.plant.feeds_g().last()
                {
                    use plc::events::EventKind as K;
                    let learning: Vec<String> = s.events[events_seen..]
                        .iter()
                        .filter_map(|e| match &e.kind {
                            K::FillFall {
                                knee_g,
                                slope_pct_per_kg,
                            } => Some(format!(
                                "fill fall from {knee_g:.0} g at {slope_pct_per_kg:.2} %/kg"
                            )),
                            K::FillFallDropped => Some("fill fall dropped".into()),
                            K::RefillSeen { dispensed_g, .. } => {
                                Some(format!("refill after {dispensed_g:.0} g"))
                            }
                            K::LearnRejected { ratio, .. } => {
                                Some(format!("rejected ratio {ratio:.4}"))
                            }
                            _ => None,
                        })
                        .collect();
                    events_seen = s.events.len();
                    // A feed of an animal that has its count is run but not counted.
                    let counted_as = animals
                        .iter()
                        .position(|&a| a == tag)
                        .filter(|&i| counts[i] < feeds_per_target);
                    records.push(FeedRecord {
                        mode: name.clone(),
                        index: run_feeds,
                        target_g: intent_target,
                        measured_g: m,
                        hopper_g: s.plant.hopper_g(),
                        learning: learning.join(";"),
                        counted: counted_as.is_some(),
                    });
                    run_feeds += 1;
                    if let Some(i) = counted_as {
                        counts[i] += 1;
                        feeds.push((intent_target, m));
                    }
                }
            }
        }
        if short(&counts) {
            let have: Vec<String> = animals
                .iter()
                .zip(&counts)
                .map(|(a, c)| format!("tag {a}: {c}"))
                .collect();
            return Err(Error::Other(format!(
                "mode {mode:?}: not {feeds_per_target} feeds of every animal in {limit_s} s \
                 of virtual time ({}; alarms {:?})",
                have.join(", "),
                s.program.alarms()
            )));
        }
        let mut fig = figures(&name, &feeds);
        let mut counts = std::collections::BTreeMap::new();
        let later: Vec<(f64, f64)> = feeds
            .iter()
            .filter(|(t, _)| {
                let c = counts.entry(t.to_bits()).or_insert(0);
                *c += 1;
                *c > 10
            })
            .copied()
            .collect();
        // With ten feeds per target or fewer there is nothing after the first ten: no
        // figures (null in the JSON, n/a in the table), not the figures of no feeds (0).
        fig.after_first_ten = (!later.is_empty()).then(|| Box::new(figures(&name, &later)));
        out.push(fig);
    }
    Ok(AccuracyBench {
        plant_seed: base.config.plant.seed,
        feeds_per_target,
        modes: out,
        records,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_two_middles() {
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[1.0, 2.0]), Some(1.5));
        assert_eq!(median(&[f64::NAN, 5.0]), Some(5.0));
        assert_eq!(median(&[f64::NAN]), None);
        assert_eq!(median(&[]), None);
    }

    /// The bench plant's bin runs empty about every 17 rounds and waits 20 s for its refill;
    /// the visits in that wait pass unfed, so the round robin of feeds slips by an animal.
    /// Every target must still get exactly its count (before, 20 / 21 / 19 here), the feed of
    /// an animal past its count being run but not counted.
    #[test]
    fn every_target_gets_its_count_of_feeds_across_a_refill() {
        let base = crate::config::parse(ACCURACY_TOML, "<bench-accuracy>", None).unwrap();
        let n = 20;
        let r = accuracy(&base, &[plc::config::DosingMode::Timed], n).unwrap();
        let m = &r.modes[0];
        let per_target: Vec<(f64, usize)> =
            m.targets.iter().map(|t| (t.target_g, t.feeds)).collect();
        assert_eq!(per_target, [(300.0, n), (450.0, n), (700.0, n)]);
        assert_eq!(m.feeds, 3 * n);
        let counted = r.records.iter().filter(|f| f.counted).count();
        assert_eq!(counted, 3 * n);
        // The slip happened (else this run tests nothing) and what was not counted came
        // after its target had its count.
        let extra: Vec<usize> = r
            .records
            .iter()
            .filter(|f| !f.counted)
            .map(|f| f.index)
            .collect();
        assert!(!extra.is_empty(), "no refill slip in {n} rounds");
        for i in extra {
            let t = r.records[i].target_g;
            let before = r.records[..i]
                .iter()
                .filter(|f| f.counted && f.target_g == t)
                .count();
            assert_eq!(
                before, n,
                "feed {i} of {t} g not counted with {before} before it"
            );
        }
        assert!(r.records.iter().enumerate().all(|(i, f)| f.index == i));
    }

    /// The simulated default's plant run in `gravimetric` mode: its fall and cell lag are the
    /// ones the preact's seeds assume, so the first feed of each key closes near its ration.
    /// Before session 48 the plant had neither and the first feeds closed 40 / 27 / 17 %
    /// short (180 g of 300). Now they come out +1.9 / +0.95 / −0.79 %: the first preact is
    /// sized on the profile's rate, which the plant's (the paper's Table 3) exceeds by 3.5 and
    /// 2.8 % for the lamb and ewe and falls short of by 4.2 % for the ram (the errors' signs),
    /// and the later feeds learn it; 3 % holds that with room and fails the old plant by a
    /// factor of six.
    #[test]
    fn the_simulated_default_doses_its_first_gravimetric_feeds_on_target() {
        let base = crate::config::embedded_sim().unwrap();
        let r = accuracy(&base, &[plc::config::DosingMode::Gravimetric], 1).unwrap();
        assert_eq!(r.records.len(), 3);
        for f in &r.records {
            let err = (f.measured_g - f.target_g) / f.target_g;
            assert!(err.abs() < 0.03, "{} g for {} g", f.measured_g, f.target_g);
        }
    }

    /// Two animals of one ration would pool into one row of twice the count.
    #[test]
    fn two_animals_of_one_ration_are_refused() {
        let text = ACCURACY_TOML.replacen("ration_g = 450.0", "ration_g = 300.0", 1);
        let base = crate::config::parse(&text, "<two-lambs>", None).unwrap();
        let e = accuracy(&base, &[plc::config::DosingMode::Timed], 1)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("<two-lambs>: bench accuracy gives figures per target mass")
                && e.contains("(tag 300)")
                && e.contains("(tag 236) both have ration_g = 300"),
            "{e}"
        );
    }

    #[test]
    fn ten_feeds_or_fewer_have_no_figures_after_the_first_ten() {
        let base = crate::config::parse(ACCURACY_TOML, "<bench-accuracy>", None).unwrap();
        let r = accuracy(&base, &[plc::config::DosingMode::Timed], 2).unwrap();
        let m = &r.modes[0];
        assert_eq!(m.feeds, 2 * base.config.roster.len());
        assert!(m.after_first_ten.is_none(), "{:?}", m.after_first_ten);
        let json = serde_json::to_value(&r).unwrap();
        assert!(json["modes"][0]["after_first_ten"].is_null(), "{json}");
    }

    #[test]
    fn a_load_cell_rate_is_a_positive_number_of_hz() {
        assert_eq!(load_cell_hz("80"), Ok(80.0));
        assert_eq!(load_cell_hz(" 1e3 "), Ok(1000.0));
        for bad in ["0", "-80", "inf", "NaN"] {
            let e = load_cell_hz(bad).unwrap_err();
            assert!(e.contains("must be a positive number of Hz"), "{bad}: {e}");
        }
        let e = load_cell_hz("fast").unwrap_err();
        assert!(
            e.contains("not a number of Hz") && e.contains("\"fast\""),
            "{e}"
        );
    }

    #[test]
    fn the_bench_ledger_is_in_the_bench_directory() {
        let dir = std::path::Path::new("/tmp/feedstation-bench-1-bare");
        let real = std::path::Path::new("/var/lib/feedstation/ledger.db");
        assert_eq!(bench_ledger_path(dir, real), dir.join("ledger.db"));
    }

    #[test]
    fn a_scan_bench_writes_nothing_into_the_station_ledger() {
        // The station's state directory as FEEDSTATION_STATE_DIR sets it: the configuration
        // resolved the ledger into it at load time.
        let state = tempfile::tempdir().unwrap();
        let mut loaded = crate::config::embedded_sim().unwrap();
        loaded.state_dir = state.path().to_path_buf();
        let ledger = loaded.config.ledger.as_mut().unwrap();
        ledger.path = state.path().join(ledger.path.file_name().unwrap());
        let rt = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .unwrap();
        let r = rt.block_on(scan(loaded, 1.0, None)).unwrap();
        assert!(r.scan.cycles > 0);
        let left: Vec<_> = std::fs::read_dir(state.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert!(left.is_empty(), "left in the state directory: {left:?}");
    }
}
