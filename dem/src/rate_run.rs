//! The `rates` computation: every (class, baffle, replicate) hopper case in parallel with a
//! progress bar, aggregated into a [`rates::RateTable`] with mean and SD per entry, clogged
//! entries marked, provenance (inputs hash, version, seed, case sizes), and two caches: the
//! table by its inputs hash, and every case by its own hash ([`CaseCache`]), so an
//! interrupted table resumes and tables share the cases they have in common.

use crate::DemError;
use crate::exec::Exec;
use crate::material;
use crate::scenario::hopper::{self, Discharge, HopperCase};
use rates::{Provenance, RateEntry, RateTable};
use sha2::Digest;
use std::path::{Path, PathBuf};

/// Name of the steady-rate estimator (part of the inputs hash, so a change of estimator
/// invalidates cached tables).
pub const ESTIMATOR: &str =
    "ls-slope t>=lift+0.1s to 80% of bed; clog = 0.3 s stall with the bed at rest";

/// The engine's physics revision, part of every cache key: raised with a change that moves
/// results within one crate version (every commit so far is 0.1.0), so that entries the
/// older engine computed are not served. 2 (session 41): the rotation update's midpoint
/// rule (every clump run's last bits) and one contact per nearest point of a mesh (gated
/// cases' cheeks and baffle corners); 1: everything before.
pub const ENGINE_REVISION: u32 = 2;

/// What to compute.
#[derive(Debug, Clone, PartialEq)]
pub struct RatesRequest {
    pub classes: Vec<String>,
    pub baffles_mm: Vec<f64>,
    pub slope_deg: f64,
    pub replicates: u32,
    pub seed: u64,
    /// Template for every case (class, baffle, seed are overwritten).
    pub template: HopperCase,
    pub threads: usize,
    pub command: String,
}

impl RatesRequest {
    /// A table of `classes` × `baffles_mm` on `template`'s case at the paper's 63° with the
    /// rate table's defaults (three replicates from seed 1, one thread, no command line
    /// recorded); set the fields to change them.
    pub fn new(classes: &[&str], baffles_mm: &[f64], template: HopperCase) -> Self {
        RatesRequest {
            classes: classes.iter().map(|c| c.to_string()).collect(),
            baffles_mm: baffles_mm.to_vec(),
            slope_deg: 63.0,
            replicates: 3,
            seed: 1,
            template,
            threads: 1,
            command: String::new(),
        }
    }

    /// The cases in table order; replicate r uses seed `seed + r`.
    pub fn cases(&self) -> Vec<HopperCase> {
        let mut v = Vec::new();
        for c in &self.classes {
            for &b in &self.baffles_mm {
                for r in 0..self.replicates {
                    v.push(HopperCase {
                        class: c.clone(),
                        baffle_mm: b,
                        slope_deg: self.slope_deg,
                        seed: self.seed + r as u64,
                        ..self.template.clone()
                    });
                }
            }
        }
        v
    }

    /// Refuses a request that cannot give a valid table, before any case runs: an empty or
    /// unknown class, a class or opening given twice (the table would hold two entries for
    /// it; openings in the same micrometre are one), an opening that is not a positive
    /// number of mm, no replicates, seeds past `u64::MAX`, any case that [`hopper::check`]
    /// refuses (the bin slope among them), a user's bin STL that does not parse, and any case
    /// whose world cannot be built ([`hopper::preflight`], without a time step: the walls,
    /// a user's STL placed and checked, a lattice fill's cells counted, a random fill
    /// placed for each class's first seed, a settled bed read and matched to the case),
    /// named by class, opening and seed with the build's error.
    pub fn check(&self) -> Result<(), DemError> {
        if self.classes.is_empty() || self.baffles_mm.is_empty() {
            return Err(DemError::Config(
                "a rate table needs at least one class (--class) and one baffle opening \
                 (--baffle-mm)"
                    .into(),
            ));
        }
        let db = material::MaterialDb::paper();
        for (k, c) in self.classes.iter().enumerate() {
            db.class(c)?;
            if self.classes[..k].contains(c) {
                return Err(DemError::Config(format!(
                    "class {c} is given twice (--class): the table would hold two entries for \
                     each of its openings"
                )));
            }
        }
        for (k, &b) in self.baffles_mm.iter().enumerate() {
            if !(b > 0.0 && b.is_finite()) {
                return Err(DemError::Config(format!(
                    "baffle opening {b} mm (--baffle-mm) must be a positive number of mm"
                )));
            }
            // Openings in the same micrometre are one point of the PLC's rate curve (and
            // one entry of the table, which refuses the second).
            let um = |mm: f64| (mm * 1000.0).round();
            if let Some(&o) = self.baffles_mm[..k].iter().find(|&&o| um(o) == um(b)) {
                return Err(DemError::Config(if o == b {
                    format!(
                        "baffle opening {b} mm is given twice (--baffle-mm): the table would \
                         hold two entries for it in every class"
                    )
                } else {
                    format!(
                        "baffle openings {o} and {b} mm (--baffle-mm) lie in the same \
                         micrometre: one point of the rate curve, given twice"
                    )
                }));
            }
        }
        if self.replicates == 0 {
            return Err(DemError::Config("--replicates must be at least 1".into()));
        }
        if self
            .seed
            .checked_add(u64::from(self.replicates) - 1)
            .is_none()
        {
            return Err(DemError::Config(format!(
                "seeds {} to {} + {} (--seed, --replicates) run past the largest seed",
                self.seed,
                self.seed,
                self.replicates - 1
            )));
        }
        for c in self.cases() {
            hopper::check(&c)?;
        }
        self.check_flow_window()?;
        // Every case reads the same user's bin: a file that is no STL fails them all.
        if let Some(stl) = &self.template.bin_stl {
            stl.triangles()?;
        }
        // Every case's world built as its run would build it, without a step: a fill that
        // does not fit the bin, a user's STL that does not fit the slice or the gate, a
        // settled bed that does not fit the case, found now rather than when the case's turn
        // comes. One build per class: the opening changes nothing of a build and the seed
        // nothing of a lattice fill's or a settled bed's; a random fill does depend on the
        // seed and is built for the first seed alone (`hopper::preflight`).
        hopper::preflight(&self.cases())
    }

    /// Refuses a flow window (`--max-flow-s`) too short for the steady rate: the steady window
    /// starts [`hopper::STEADY_DELAY_S`] after the baffle's stroke, and the flow window must
    /// leave room in it for the [`hopper::STEADY_MIN_SAMPLES`] samples the slope is fitted to
    /// ([`hopper::min_flow_time`]). In a shorter one every case's rate would be the mean over
    /// the whole flow, opening stroke included, written as if it were steady. Every case has
    /// the template's stroke and window.
    pub fn check_flow_window(&self) -> Result<(), DemError> {
        let t = &self.template;
        let min = hopper::min_flow_time(t.lift_time);
        // (1e-9: 0.05 + 0.1 + 3 × 0.02 is 0.21000000000000002 in floating point, and the
        // 0.21 the message asks for must pass.)
        if t.max_flow_time >= min - 1e-9 {
            return Ok(());
        }
        Err(DemError::Config(format!(
            "the flow window --max-flow-s {} s is too short for a steady rate: the rate is the \
             slope fitted to at least {} samples {} s apart from {} s after the {} s baffle \
             stroke (from {} s) until 80 % of the bed has passed, and a window that ends at {} s \
             leaves no room for them (every entry would be the mean rate over the whole flow, \
             the opening stroke included); give --max-flow-s {} or more for the {} s stroke",
            t.max_flow_time,
            hopper::STEADY_MIN_SAMPLES,
            hopper::SAMPLE_DT,
            hopper::STEADY_DELAY_S,
            secs(t.lift_time),
            secs(t.lift_time + hopper::STEADY_DELAY_S),
            t.max_flow_time,
            secs(min),
            secs(t.lift_time),
        )))
    }

    /// SHA-256 over every input that determines the result: the cases, the material tables
    /// and the engine version.
    pub fn inputs_hash(&self) -> String {
        self.inputs_hash_at(ENGINE_REVISION)
    }

    /// [`RatesRequest::inputs_hash`] as the engine of physics revision `revision` keyed it
    /// (a table computed before a revision keeps the hash of its own).
    pub fn inputs_hash_at(&self, revision: u32) -> String {
        let keyed: Vec<HopperCase> = self.cases().iter().map(HopperCase::keyed).collect();
        key_digest_at(&serde_json::to_string(&keyed).unwrap_or_default(), revision)
    }
}

/// SHA-256 (hex) of a JSON text of cases with the material tables, the engine version and
/// physics revision ([`ENGINE_REVISION`]) and the estimator name: the key of every cache
/// entry (a drum adds its own estimator's constants to its case's JSON, `drum::cache_key`).
pub fn key_digest(cases_json: &str) -> String {
    key_digest_at(cases_json, ENGINE_REVISION)
}

/// [`key_digest`] as the engine of physics revision `revision` computed it.
pub fn key_digest_at(cases_json: &str, revision: u32) -> String {
    let mut h = sha2::Sha256::new();
    h.update(cases_json);
    h.update(material::PELLETS_CSV);
    h.update(material::MATERIALS_CSV);
    h.update(material::STEEL_CSV);
    h.update(env!("CARGO_PKG_VERSION"));
    // Revision 1 added nothing, so the keys of entries computed before it existed hold.
    if revision > 1 {
        h.update(format!("engine revision {revision}"));
    }
    h.update(ESTIMATOR);
    crate::hex(&h.finalize())
}

/// The inputs hash of one case (same inputs as [`RatesRequest::inputs_hash`], through
/// [`HopperCase::keyed`]): the key of its [`CaseCache`] entry.
pub fn case_hash(case: &HopperCase) -> String {
    key_digest(&serde_json::to_string(&case.keyed()).unwrap_or_default())
}

/// One file per computed case under `<cache dir>/cases/`, named by [`case_hash`]. A case is
/// stored as soon as it finishes (written to a temporary file, then renamed, so a killed run
/// leaves no half entry), so a table that is interrupted resumes where it stopped, and a
/// table that adds replicates or baffle heights, or a `discharge` run of one of its cases,
/// reuses what was computed.
#[derive(Debug, Clone)]
pub struct CaseCache {
    dir: PathBuf,
}

impl CaseCache {
    /// The case cache inside a cache directory.
    pub fn new(cache_dir: &Path) -> Self {
        CaseCache {
            dir: cache_dir.join("cases"),
        }
    }

    /// Makes sure entries can be stored: the directory is created if missing and a probe
    /// file written to it and removed ([`probe_writable_dir`]).
    pub fn probe(&self) -> Result<(), DemError> {
        probe_writable_dir(&self.dir)
    }

    /// Where `case` is (or would be) stored.
    pub fn path(&self, case: &HopperCase) -> PathBuf {
        self.entry(&format!("case-{}", case_hash(case)))
    }

    /// The stored result of `case`, if any. An entry that exists but does not parse is an
    /// error naming the file (delete it to recompute), not a silent re-run.
    pub fn load(&self, case: &HopperCase) -> Result<Option<Discharge>, DemError> {
        self.load_entry(&self.path(case))
    }

    /// Stores the result of `case`.
    pub fn store(&self, case: &HopperCase, result: &Discharge) -> Result<(), DemError> {
        self.store_entry(&self.path(case), result)
    }

    /// The file of the entry `name` (a kind prefix and a [`key_digest`]; the hopper's are
    /// `case-<hash>`, the drum's `drum-<hash>`).
    pub fn entry(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json"))
    }

    /// The stored entry at `path`, if any; one that does not parse is an error naming the
    /// file.
    pub fn load_entry<T: serde::de::DeserializeOwned>(
        &self,
        path: &Path,
    ) -> Result<Option<T>, DemError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(DemError::Io {
                    path: path.display().to_string(),
                    source,
                });
            }
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| DemError::Snapshot {
                path: path.display().to_string(),
                problem: format!("{e} (a damaged case cache entry: delete it to recompute)"),
            })
    }

    /// Stores `result` at `path` (a temporary file renamed into place).
    pub fn store_entry<T: serde::Serialize>(
        &self,
        path: &Path,
        result: &T,
    ) -> Result<(), DemError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| DemError::Write { path, source }
        };
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        write_json(path, result)
    }

    /// The stored result of `case`, or a fresh run on `threads` stored for next time; the
    /// flag says whether it came from the cache.
    pub fn load_or_run(
        &self,
        case: &HopperCase,
        threads: usize,
    ) -> Result<(Discharge, bool), DemError> {
        self.load_or_run_observed(case, threads, 0.0, &mut |_| {})
    }

    /// [`Self::load_or_run`] with a progress observer for a computed case (see
    /// [`hopper::run_observed`]; a cached case reports nothing).
    pub fn load_or_run_observed(
        &self,
        case: &HopperCase,
        threads: usize,
        every_s: f64,
        observe: &mut dyn FnMut(&hopper::FlowProgress),
    ) -> Result<(Discharge, bool), DemError> {
        self.load_or_compute(&self.path(case), || {
            hopper::run_observed(case, threads, every_s, observe)
        })
    }

    /// The entry at `path`, or `compute`'s result stored there for next time (any
    /// scenario's: the hopper's cases, the drum's runs); the flag says whether it came from
    /// the cache.
    pub fn load_or_compute<T: serde::Serialize + serde::de::DeserializeOwned>(
        &self,
        path: &Path,
        compute: impl FnOnce() -> Result<T, DemError>,
    ) -> Result<(T, bool), DemError> {
        if let Some(d) = self.load_entry(path)? {
            return Ok((d, true));
        }
        let d = compute()?;
        self.store_entry(path, &d)?;
        Ok((d, false))
    }
}

/// Writes `bytes` to `path` whole or not at all: into a temporary file beside it (named by
/// the process and a counter, so concurrent writers sharing a directory do not meet), then
/// renamed over `path`. A write that fails (a full disk) removes the temporary file and leaves
/// an existing `path` as it was; a process killed mid-write leaves at most a stray
/// `.tmp` file, never a half-written `path`. A `path` that is a symbolic link is written
/// through (its target replaced or, for a dangling link, created; the link kept). A file
/// replaced keeps its permissions. The error names the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DemError> {
    static TMPS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    // The file a chain of links ends at, whether it exists or not (`canonicalize` fails on
    // a dangling link, which the rename then replaced by a file).
    let mut resolved = path.to_path_buf();
    for _ in 0..40 {
        let Ok(to) = std::fs::read_link(&resolved) else {
            break;
        };
        resolved = match resolved.parent() {
            Some(dir) if to.is_relative() => dir.join(to),
            _ => to,
        };
    }
    let path = resolved.as_path();
    let io = |p: &Path| {
        let path = p.display().to_string();
        move |source| DemError::Write { path, source }
    };
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(
        ".tmp{}-{}",
        std::process::id(),
        TMPS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let tmp = path.with_file_name(name);
    let kept = std::fs::metadata(path).ok().map(|m| m.permissions());
    let written = std::fs::write(&tmp, bytes)
        .and_then(|()| kept.map_or(Ok(()), |p| std::fs::set_permissions(&tmp, p)))
        .map_err(io(&tmp))
        .and_then(|()| std::fs::rename(&tmp, path).map_err(io(path)));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// `value` as JSON at `path`, whole or not at all ([`write_atomic`]).
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), DemError> {
    let js = serde_json::to_string(value).map_err(|e| DemError::Snapshot {
        path: path.display().to_string(),
        problem: e.to_string(),
    })?;
    write_atomic(path, js.as_bytes())
}

/// The JSON file at `path`; a file that cannot be read or parsed is an error naming it.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DemError> {
    let text = std::fs::read_to_string(path).map_err(|source| DemError::Io {
        path: path.display().to_string(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| DemError::Snapshot {
        path: path.display().to_string(),
        problem: e.to_string(),
    })
}

/// Makes sure files can be created in `dir`, before anything is computed that would be
/// written there: the directory is created if missing, and a probe file is written to it and
/// removed. The error names the directory.
pub fn probe_writable_dir(dir: &Path) -> Result<(), DemError> {
    std::fs::create_dir_all(dir).map_err(|source| DemError::Write {
        path: dir.display().to_string(),
        source,
    })?;
    probe_existing_dir(dir)
}

/// A probe file written to the existing directory `dir` and removed; the error names `dir`.
fn probe_existing_dir(dir: &Path) -> Result<(), DemError> {
    use std::io::Write;
    static PROBES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let err = |source| DemError::Write {
        path: dir.display().to_string(),
        source,
    };
    let probe = dir.join(format!(
        ".write-probe-{}-{}",
        std::process::id(),
        PROBES.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .and_then(|mut f| {
            let written = f.write_all(b"probe\n");
            drop(f);
            let removed = std::fs::remove_file(&probe);
            written.and(removed)
        })
        .map_err(err)
}

/// Makes sure the table can be written to `out` before anything is computed, without
/// leaving anything behind: an existing `out` must be a file that opens for writing (opened
/// to append, which leaves it as it is); a missing one is created and removed again in its
/// directory. A missing directory is not made here (the write makes it, as `mkdir -p`
/// would): its nearest existing ancestor must be a directory that takes a file (a probe,
/// created and removed). So a refused or interrupted run leaves no new directory. The error
/// names the path at fault.
pub fn check_output(out: &Path) -> Result<(), DemError> {
    let err = |p: &Path| {
        let path = p.display().to_string();
        move |source| DemError::Write { path, source }
    };
    let parent = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    // The nearest ancestor of `out` that exists (`out`'s own directory when it exists).
    let mut existing = parent;
    while std::fs::symlink_metadata(existing).is_err() {
        match existing.parent() {
            Some(up) if !up.as_os_str().is_empty() => existing = up,
            _ => {
                existing = Path::new(".");
                break;
            }
        }
    }
    if existing != parent {
        // `out`'s directory is missing: nothing to check but that it can be made.
        return match std::fs::metadata(existing) {
            Ok(m) if m.is_dir() => probe_existing_dir(existing),
            Ok(_) => Err(DemError::Write {
                path: existing.display().to_string(),
                source: std::io::Error::new(std::io::ErrorKind::NotADirectory, "not a directory"),
            }),
            Err(e) => Err(err(existing)(e)),
        };
    }
    match std::fs::metadata(out) {
        Ok(m) if m.is_dir() => Err(DemError::Write {
            path: out.display().to_string(),
            source: std::io::Error::new(std::io::ErrorKind::IsADirectory, "is a directory"),
        }),
        Ok(_) => std::fs::OpenOptions::new()
            .append(true)
            .open(out)
            .map(drop)
            .map_err(err(out)),
        Err(_) => std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(out)
            .and_then(|f| {
                drop(f);
                std::fs::remove_file(out)
            })
            .map_err(|e| {
                // Under a plain file the directory is at fault, not `out`.
                if std::fs::metadata(parent).is_ok_and(|m| !m.is_dir()) {
                    err(parent)(e)
                } else {
                    err(out)(e)
                }
            }),
    }
}

/// How much of a [`compute`] came from the cache.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CacheUse {
    /// The whole table was served by its inputs hash.
    pub table: bool,
    /// Cases served from the [`CaseCache`] (all of them when `table`).
    pub cases: usize,
}

/// Default cache directory, after the XDG base-directory spec:
/// `$XDG_CACHE_HOME/feedstation-dem`, else `$HOME/.cache/feedstation-dem`
/// ([`cache_dir_from`] on the process's environment). With neither set (a service without
/// `HOME`) it is an error asking for `--cache-dir`: a path relative to the working directory
/// would put a cache wherever the command happens to run (it used to be `./target/dem-cache`).
pub fn default_cache_dir() -> Result<PathBuf, DemError> {
    cache_dir_from(std::env::var_os("XDG_CACHE_HOME"), std::env::var_os("HOME"))
}

/// The default cache directory for these values of `XDG_CACHE_HOME` and `HOME`. An empty or
/// relative value counts as unset (the XDG spec: such a path is invalid and is ignored).
pub fn cache_dir_from(
    xdg_cache_home: Option<std::ffi::OsString>,
    home: Option<std::ffi::OsString>,
) -> Result<PathBuf, DemError> {
    let absolute = |v: Option<std::ffi::OsString>| v.map(PathBuf::from).filter(|p| p.is_absolute());
    if let Some(x) = absolute(xdg_cache_home) {
        return Ok(x.join("feedstation-dem"));
    }
    if let Some(h) = absolute(home) {
        return Ok(h.join(".cache").join("feedstation-dem"));
    }
    Err(DemError::NoCacheDir)
}

/// `given`, else [`default_cache_dir`].
pub fn cache_dir_or_default(given: Option<PathBuf>) -> Result<PathBuf, DemError> {
    given.map_or_else(default_cache_dir, Ok)
}

/// Seconds for a message, to the microsecond, without trailing zeros (0.15, not
/// 0.15000000000000002).
pub(crate) fn secs(t: f64) -> String {
    let s = format!("{t:.6}");
    let s = s.trim_end_matches('0');
    s.strip_suffix('.').unwrap_or(s).to_string()
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let m = v.iter().sum::<f64>() / n;
    let sd = if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (m, sd)
}

/// Aggregates per-case results (in [`RatesRequest::cases`] order) into table entries. An
/// entry is clogged when more than half of its replicates clogged; its rate is then 0,
/// otherwise the mean and SD are over the flowing replicates.
///
/// A case that passes no feed in its window (a steady rate of 0, the bed left above the gate)
/// without meeting the clog rule (a 0.3 s stall with the bed at rest, [`hopper::stalled`]) is
/// neither: a window too short to show a stall (shorter than the stroke and
/// [`hopper::STALL_S`]) ends so. An entry whose flowing replicates all passed nothing would
/// be a zero rate not marked clogged, which a rate table refuses: it is a
/// [`DemError::NoRate`] naming the entry and its cases instead (the computed cases stay in
/// the case cache). Results that are not one per case are an error too.
///
/// A flowing replicate whose bed drained before the steady window could hold its samples
/// ([`hopper::rate_is_steady`]: a fill too small for the opening) has the mean rate over the
/// whole flow, opening stroke included, not a steady rate. An entry that is not clogged and
/// has such a replicate is not written as if it were measured: every such entry of the table
/// is named in one [`DemError::NoSteadyRate`] (its cases stay in the case cache), which asks
/// for a larger `--fill-g`. (Marking such an entry in the table instead would leave a
/// number that every reader of a table, the PLC's curve, the plant, `analyze`, learning's
/// prior, takes for a steady rate unless each learns the mark; a bed too small for its
/// opening is fixed by the fill, at the cost of a rerun.)
pub fn aggregate(req: &RatesRequest, results: &[Discharge]) -> Result<Vec<RateEntry>, DemError> {
    let mut out = Vec::new();
    let mut unsteady = Vec::new();
    let n = req.replicates as usize;
    let want = req.classes.len() * req.baffles_mm.len() * n;
    if results.len() != want {
        return Err(DemError::Config(format!(
            "{} case results for a table of {want} cases",
            results.len()
        )));
    }
    let mut k = 0;
    for c in &req.classes {
        for &b in &req.baffles_mm {
            let rs = &results[k..k + n];
            k += n;
            let clogged_n = rs.iter().filter(|d| d.clogged).count();
            let clogged = 2 * clogged_n > n;
            let flowing: Vec<f64> = rs
                .iter()
                .filter(|d| !d.clogged)
                .map(|d| d.rate_kg_s * 1000.0)
                .collect();
            let (m, sd) = if clogged {
                (0.0, 0.0)
            } else {
                mean_sd(&flowing)
            };
            if !clogged && m == 0.0 {
                return Err(no_rate(req, c, b, rs, clogged_n));
            }
            if !clogged {
                unsteady.extend(not_steady(req, c, b, rs));
            }
            out.push(RateEntry {
                class: c.clone(),
                slope_deg: req.slope_deg,
                baffle_mm: b,
                rate_g_per_s: m,
                sd_g_per_s: sd,
                replicates: if clogged {
                    n as u32
                } else {
                    flowing.len() as u32
                },
                clogged,
            });
        }
    }
    if !unsteady.is_empty() {
        return Err(DemError::NoSteadyRate {
            entries: unsteady.join("; "),
            problem: format!(
                "a rate table holds steady rates only: the slope of at least {} samples from \
                 {} s after the {} s baffle stroke until 80 % of the bed has passed. These beds \
                 drained before that (the fill is too small for the opening); raise --fill-g, \
                 now {} g, so that the bed lasts past the window's start. The computed cases \
                 stay in the case cache.",
                hopper::STEADY_MIN_SAMPLES,
                hopper::STEADY_DELAY_S,
                secs(req.template.lift_time),
                secs(req.template.fill_kg * 1e3)
            ),
        });
    }
    Ok(out)
}

/// What each flowing replicate of an entry (class `c`, opening `b`, replicates `rs`) whose rate
/// is no steady rate ([`hopper::rate_is_steady`]) did: its seed, the samples its steady window
/// held, and when 80 % of its bed had passed (or its samples ended).
fn not_steady(req: &RatesRequest, c: &str, b: f64, rs: &[Discharge]) -> Vec<String> {
    let lift = req.template.lift_time;
    rs.iter()
        .enumerate()
        .filter(|(_, d)| !d.clogged && !hopper::rate_is_steady(&d.samples, lift, d.mass_total_kg))
        .map(|(r, d)| {
            let held = hopper::steady_window(&d.samples, lift, d.mass_total_kg).len();
            let drained = d
                .samples
                .iter()
                .find(|s| s.1 > hopper::STEADY_MASS_SHARE * d.mass_total_kg)
                .map(|s| {
                    format!(
                        "80 % of its {:.1} g had passed by {} s",
                        d.mass_total_kg * 1e3,
                        secs(s.0)
                    )
                })
                .unwrap_or_else(|| {
                    format!(
                        "its samples end at {} s",
                        secs(d.samples.last().map_or(0.0, |s| s.0))
                    )
                });
            format!(
                "class {c} at {} mm, seed {}: {drained}, and its steady window from {} s held \
                 {held} of the {} samples (its {:.3} kg/s is the mean over the whole flow)",
                mm_text(b / 1000.0),
                req.seed + r as u64,
                secs(lift + hopper::STEADY_DELAY_S),
                hopper::STEADY_MIN_SAMPLES,
                d.rate_kg_s
            )
        })
        .collect()
}

/// The error of an entry (class `c`, opening `b`, replicates `rs`) that is neither clogged
/// nor flowing: each unclogged case's seed, window and mass through, and the rule.
fn no_rate(req: &RatesRequest, c: &str, b: f64, rs: &[Discharge], clogged_n: usize) -> DemError {
    let cases: Vec<String> = rs
        .iter()
        .enumerate()
        .filter(|(_, d)| !d.clogged)
        .map(|(r, d)| {
            format!(
                "seed {} passed {:.1} of {:.1} g in its {:.2} s flow window (steady rate {} kg/s)",
                req.seed + r as u64,
                (d.mass_total_kg - d.mass_left_kg) * 1e3,
                d.mass_total_kg * 1e3,
                d.samples.last().map(|s| s.0).unwrap_or(0.0),
                d.rate_kg_s
            )
        })
        .collect();
    DemError::NoRate {
        class: c.to_string(),
        baffle_mm: b,
        problem: format!(
            "no feed rate and no clog: {}; {clogged_n} of {} replicate(s) clogged (the clog \
             rule: nothing through the zone for {} s with more than 10 % of the bed above the \
             gate, all of it at rest), so the entry is neither a rate nor a clog; a flow window \
             (--max-flow-s) longer than {} s (the {} s stroke and the {} s stall) lets a case \
             show one or the other",
            cases.join("; "),
            rs.len(),
            hopper::STALL_S,
            req.template.lift_time + hopper::STALL_S,
            req.template.lift_time,
            hopper::STALL_S
        ),
    }
}

/// The provenance's free-text case description: case sizes, stiffness and time-step
/// choices, the estimator, replicates, and the user's bin STL (path, SHA-256, unit) if any.
/// Its words stay those of the shipped tables (a test compares them with
/// `config/rates-dem.toml`'s): the rule that refuses a bed drained before the window
/// (`hopper::STEADY_MIN_SAMPLES`) is the tool's, written in no table.
pub fn provenance_case(req: &RatesRequest, spheres: usize) -> String {
    let t = &req.template;
    format!(
        "{} {:.0} mm of the 500 mm trough (rate scaled by 500/{:.0}); {}; {:.0} g of pellets ({}, up to {} spheres) per case; shear moduli x{}, surface energy x{}^{}{}; dt = {} of the Rayleigh step; baffle stroke {} s; steady rate = least-squares slope of the {} s samples from {} s after the baffle stroke until 80 % of the bed has passed or the {} s flow window ends; clogged = nothing through the zone for 0.3 s with more than 10 % of the mass above the gate and all of it slower than 5 cm/s; {} replicate(s) per entry, seeds {}..{}",
        if t.end_walls {
            "walled section (steel end walls)"
        } else {
            "periodic slice"
        },
        t.slice * 1e3,
        t.slice * 1e3,
        match &t.bin_stl {
            None => format!(
                "bin truncated to the {:.0} mm next to the gate",
                t.trunc_width * 1e3
            ),
            Some(stl) => format!(
                "user bin walls from STL {} (SHA-256 {}, {} m per unit) in place of the stock bin's floor and back wall",
                stl.path, stl.sha256, stl.scale
            ),
        },
        t.fill_kg * 1e3,
        rod_text(req),
        spheres,
        t.stiffness_scale,
        t.stiffness_scale,
        t.cohesion_exponent,
        model_text(t),
        t.dt_fraction,
        t.lift_time,
        hopper::SAMPLE_DT,
        hopper::STEADY_DELAY_S,
        t.max_flow_time,
        req.replicates,
        req.seed,
        req.seed + req.replicates as u64 - 1
    )
}

/// Spheres per pellet rod, as the provenance says it.
fn rod_text(req: &RatesRequest) -> String {
    use crate::scenario::hopper::RodSpheres;
    match req.template.rod {
        RodSpheres::Fixed(6) => "six spheres each".into(),
        RodSpheres::Fixed(n) => format!("{n} spheres each"),
        RodSpheres::MaxGroove(g) => {
            let db = material::MaterialDb::paper();
            let per: Vec<String> = req
                .classes
                .iter()
                .filter_map(|c| db.class(c).ok())
                .map(|c| format!("{} {}", c.name, req.template.rod.for_class(c)))
                .collect();
            format!(
                "spheres per rod {} (grooves at most {} of the sphere radius)",
                per.join(", "),
                g
            )
        }
    }
}

/// A length in m as mm for the provenance: to 0.1 mm, without a trailing ".0" (3 mm, not
/// 3.0000000000000004).
fn mm_text(m: f64) -> String {
    let t = format!("{:.1}", m * 1e3);
    t.strip_suffix(".0").map(str::to_string).unwrap_or(t)
}

/// The non-default model choices of a case, each with a leading "; ".
fn model_text(t: &HopperCase) -> String {
    use crate::contact::CohesiveFriction;
    use crate::scenario::hopper::FillOrientation;
    let mut s = String::new();
    if let Some(g) = t.surface_energy {
        s += &format!("; surface energy {g} J/m2 in place of pellets.csv");
    }
    if t.wall_surface_energy > 0.0 {
        s += &format!(
            "; pellet-steel surface energy {} J/m2 on every wall",
            t.wall_surface_energy
        );
    }
    match t.cohesive_friction {
        CohesiveFriction::ThorntonYin => {}
        CohesiveFriction::Repulsive => s += "; cohesive Coulomb limit on the repulsive JKR force",
        CohesiveFriction::Net => s += "; cohesive Coulomb limit on the net normal force",
    }
    match t.fill {
        FillOrientation::Layered => {}
        FillOrientation::RandomYaw => s += "; lattice fill with random yaw",
        FillOrientation::Random => {
            s += "; random fill (3-D orientation, random sequential addition)"
        }
    }
    s += match t.rolling {
        crate::contact::RollingModel::Directional => {
            "; rolling friction directional (each body's own angular velocity)"
        }
        crate::contact::RollingModel::Cdt => "; rolling friction cdt (relative angular velocity)",
        crate::contact::RollingModel::None => "; no rolling friction",
    };
    if t.rolling_arm == crate::contact::RollingArm::Body {
        s += " on the arm from the contact point to the pellet's centre of mass";
    }
    if t.rolling_scale != 1.0 && t.rolling != crate::contact::RollingModel::None {
        s += &format!(" with the paper's coefficients x{}", t.rolling_scale);
    }
    match t.sliding_scale {
        [1.0, 1.0] => {}
        [a, b] if a == b => s += &format!("; sliding friction at the paper's coefficients x{a}"),
        [a, b] => {
            s += &format!(
                "; sliding friction at the paper's coefficients x{a} pellet-pellet, x{b} pellet-steel"
            )
        }
    }
    if t.baffle_sliding_scale != 1.0 {
        s += &format!(
            "; pellet-steel sliding friction on the baffle x{}",
            t.baffle_sliding_scale
        );
    }
    if t.clump_contacts == crate::contact::ClumpContacts::Shared {
        s += "; the sphere contacts between two pellets share one contact's force";
    }
    if t.rolling_load == crate::contact::RollingLoad::Repulsive {
        s += "; rolling torque of cohesive contacts on the repulsive JKR force";
    }
    if t.coulomb_limit == crate::contact::CoulombLimit::Spring {
        s += "; Coulomb limit on the tangential spring alone (LIGGGHTS-PUBLIC's rule)";
    }
    if t.coulomb_limit == crate::contact::CoulombLimit::SpringCapped {
        s += "; Coulomb limit on the whole tangential force, the spring capped along it";
    }
    if t.contact_damping == crate::contact::ContactDamping::Effective {
        s += "; contact damping on the effective mass along the normal, shared per body pair";
    }
    if t.damping_tension == crate::contact::DampingTension::Clamp {
        s += "; normal force of contacts without cohesion clamped at 0 (no damping pull)";
    }
    if t.sizes == crate::scenario::hopper::PelletSizes::Mean {
        s += "; every pellet of its class's mean size";
    }
    if t.apron > 0.0 {
        s += &format!(
            "; a {} mm steel apron continuing the gate floor past the gate",
            mm_text(t.apron)
        );
    }
    if t.gate > 0.0 {
        s += &format!(
            "; a gate opening {} mm long, centred, the rest of the gate plane a fixed steel wall",
            mm_text(t.gate)
        );
    }
    if let Some(bed) = &t.start_bed {
        s += &format!(
            "; started from the settled bed {} (SHA-256 {})",
            bed.path, bed.sha256
        );
    }
    s
}

/// How many of a table's cases are done, counted by the jobs as they finish: each call of
/// `next` returns its own count, however many jobs finish at once.
struct DoneCounter(std::sync::atomic::AtomicUsize);

impl DoneCounter {
    fn starting_at(done: usize) -> Self {
        Self(std::sync::atomic::AtomicUsize::new(done))
    }

    /// Counts one more finished case and returns the count including it.
    fn next(&self) -> usize {
        self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1
    }
}

/// The progress line of one finished case when no bar can be drawn: how many of the table's
/// cases are done, the case, and its outcome (rate, clog, a bed drained before the steady
/// window, wall time) or its error.
fn case_line(done: usize, total: usize, c: &HopperCase, r: &Result<Discharge, DemError>) -> String {
    let case = format!(
        "[{done}/{total}] {} {} mm seed {}",
        c.class,
        mm_text(c.baffle_mm / 1000.0),
        c.seed
    );
    match r {
        Ok(d) if d.clogged => format!(
            "{case}: clogged, {:.0} g of {:.0} g left ({:.0} s)",
            d.mass_left_kg * 1000.0,
            d.mass_total_kg * 1000.0,
            d.wall_seconds
        ),
        Ok(d) if !hopper::rate_is_steady(&d.samples, c.lift_time, d.mass_total_kg) => format!(
            "{case}: no steady rate, drained before the window (mean over the flow {:.3} \
             kg/s) ({:.0} s)",
            d.rate_kg_s, d.wall_seconds
        ),
        Ok(d) => format!("{case}: {:.3} kg/s ({:.0} s)", d.rate_kg_s, d.wall_seconds),
        Err(e) => format!("{case}: failed: {e}"),
    }
}

/// The table cache entry of `req` (its table `f` and its cases `dj`), if it reads back whole:
/// the table parses and validates, the cases parse, and both hold as many entries and cases
/// as the request makes.
fn load_table_entry(
    req: &RatesRequest,
    f: &Path,
    dj: &Path,
) -> Result<(RateTable, Vec<Discharge>), DemError> {
    let t = RateTable::load(f)?;
    let cases: Vec<Discharge> = read_json(dj)?;
    let entries = req.classes.len() * req.baffles_mm.len();
    if t.entries.len() != entries || cases.len() != req.cases().len() {
        return Err(DemError::Snapshot {
            path: f.display().to_string(),
            problem: format!(
                "{} entries and {} cases where the request makes {entries} and {}",
                t.entries.len(),
                cases.len(),
                req.cases().len()
            ),
        });
    }
    Ok((t, cases))
}

/// Runs (or loads from the caches) the table. `cache` = None disables caching. Before any
/// case runs, the request is checked ([`RatesRequest::check`]) and, unless the table is
/// served whole, both cache directories must take files ([`probe_writable_dir`]). Every
/// computed case is stored as it finishes, so a case that fails, or an entry that
/// [`aggregate`] refuses, loses none of the others.
pub fn compute(
    req: &RatesRequest,
    cache: Option<&Path>,
    progress: bool,
) -> Result<(RateTable, Vec<Discharge>, CacheUse), DemError> {
    // The request first: nothing is loaded or run for a table that cannot be valid.
    req.check()?;
    compute_with_bar(req, cache, progress, |n| progress_bar(progress, n))
}

/// [`compute`] of a request its caller has just checked ([`RatesRequest::check`]), which is
/// not checked a second time: `dem rates` checks it before its output file, and the check
/// builds the cases' worlds ([`hopper::preflight`]: milliseconds with a lattice fill, about
/// a second for the representative table's random fills).
pub(crate) fn compute_checked(
    req: &RatesRequest,
    cache: Option<&Path>,
    progress: bool,
) -> Result<(RateTable, Vec<Discharge>, CacheUse), DemError> {
    compute_with_bar(req, cache, progress, |n| progress_bar(progress, n))
}

/// The progress bar of [`compute`]: drawn on a terminal, hidden otherwise (or without
/// `progress`).
fn progress_bar(progress: bool, cases: usize) -> indicatif::ProgressBar {
    if !progress {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new(cases as u64);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} cases  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

/// Reports a finished case: without a terminal to draw the bar on (a log file, nohup, a
/// service) a line per case, so that a table of hours shows where it is; on a terminal,
/// where the bar shows the progress, a line above the bar for a case that failed.
fn report_case(bar: &indicatif::ProgressBar, progress: bool, line: String, failed: bool) {
    if !progress {
        return;
    }
    if bar.is_hidden() {
        eprintln!("{line}");
    } else if failed {
        bar.println(line);
    }
}

/// [`compute`] past its check of the request (which the caller has made), with its progress
/// bar, made by `make_bar` for the number of cases once the table has not been served whole
/// (a table from the table cache draws none).
fn compute_with_bar(
    req: &RatesRequest,
    cache: Option<&Path>,
    progress: bool,
    make_bar: impl FnOnce(usize) -> indicatif::ProgressBar,
) -> Result<(RateTable, Vec<Discharge>, CacheUse), DemError> {
    let hash = req.inputs_hash();
    let cached = cache.map(|d| d.join(format!("rates-{hash}.toml")));
    let detail = cache.map(|d| d.join(format!("rates-{hash}.cases.json")));
    if let (Some(f), Some(dj)) = (&cached, &detail)
        && f.exists()
        && dj.exists()
    {
        // A table cache entry that does not read back whole (a write cut short before the
        // writes were atomic, a damaged file) is not served and does not stop the table: it
        // is a miss, rebuilt below from the case cache, which holds its every case.
        match load_table_entry(req, f, dj) {
            Ok((mut t, cases)) => {
                // A table an earlier version cached may hold an entry that is no steady
                // rate: refused here as when it is computed.
                aggregate(req, &cases)?;
                t.provenance.command = req.command.clone();
                let n = cases.len();
                return Ok((
                    t,
                    cases,
                    CacheUse {
                        table: true,
                        cases: n,
                    },
                ));
            }
            Err(e) => eprintln!("ignoring the table cache entry ({e}): rebuilding it"),
        }
    }
    let cases = req.cases();
    let case_cache = cache.map(CaseCache::new);
    // Both cache directories must take files before a case runs: every computed case is
    // stored as it finishes, and the table at the end.
    if let (Some(d), Some(cc)) = (cache, &case_cache) {
        probe_writable_dir(d)?;
        cc.probe()?;
    }
    let mut results: Vec<Option<Discharge>> = match &case_cache {
        Some(cc) => cases.iter().map(|c| cc.load(c)).collect::<Result<_, _>>()?,
        None => vec![None; cases.len()],
    };
    let hits = results.iter().filter(|r| r.is_some()).count();
    let bar = make_bar(cases.len());
    bar.inc(hits as u64);
    if hits > 0 {
        bar.set_message(format!("{hits} from the case cache"));
    }
    let todo: Vec<(usize, HopperCase)> = cases
        .iter()
        .enumerate()
        .filter(|(k, _)| results[*k].is_none())
        .map(|(k, c)| (k, c.clone()))
        .collect();
    let exec = Exec::with_threads(req.threads)?;
    let finished = DoneCounter::starting_at(hits);
    let ran: Vec<(usize, Result<Discharge, DemError>)> = exec.run_jobs(todo, |(k, c)| {
        let r = hopper::run(&c, 1).and_then(|d| match &case_cache {
            Some(cc) => cc.store(&c, &d).map(|()| d),
            None => Ok(d),
        });
        bar.set_message(format!("last: {} {} mm", c.class, c.baffle_mm));
        bar.inc(1);
        // Counted apart from the bar: reading the bar's position after its increment would
        // give two cases finishing together the same count.
        let done = finished.next();
        report_case(
            &bar,
            progress,
            case_line(done, cases.len(), &c, &r),
            r.is_err(),
        );
        (k, r)
    });
    bar.finish();
    for (k, r) in ran {
        results[k] = Some(r?);
    }
    let results: Vec<Discharge> = results.into_iter().flatten().collect();
    let spheres: usize = results.iter().map(|d| d.spheres).max().unwrap_or(0);
    let table = RateTable {
        provenance: Provenance {
            source: "dem".into(),
            command: req.command.clone(),
            version: env!("CARGO_PKG_VERSION").into(),
            inputs_sha256: hash,
            seed: req.seed,
            case: provenance_case(req, spheres),
        },
        entries: aggregate(req, &results)?,
    };
    table.validate()?;
    if let (Some(f), Some(dj)) = (&cached, &detail) {
        if let Some(d) = f.parent() {
            std::fs::create_dir_all(d).map_err(|source| DemError::Write {
                path: d.display().to_string(),
                source,
            })?;
        }
        write_atomic(f, table.to_toml_string().as_bytes())?;
        write_json(dj, &results)?;
    }
    Ok((
        table,
        results,
        CacheUse {
            table: false,
            cases: hits,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::V3;
    use crate::contact::{CoulombLimit, RollingLoad};
    use crate::mesh::Triangle;
    use crate::scenario::hopper::PelletSizes;
    use crate::scenario::liggghts::StartBed;

    fn request(template: HopperCase) -> RatesRequest {
        RatesRequest::new(&["B"], &[28.0], template)
    }

    /// The dozen pellets ([`HopperCase::dozen_pellets`]) with the shortest flow window a
    /// table takes ([`hopper::min_flow_time`]; the dozen's own 0.12 s is shorter than its
    /// steady window's start): for the checks of a request that is otherwise valid.
    fn table_dozen(seed: u64) -> HopperCase {
        let d = HopperCase::dozen_pellets(seed);
        HopperCase {
            max_flow_time: hopper::min_flow_time(d.lift_time),
            ..d
        }
    }

    #[test]
    fn the_provenance_names_every_non_default_choice_of_the_case() {
        // A table's free text must say what was computed: a walled trough is not a
        // periodic slice, and a shorter gate, a ledge, LIGGGHTS's Coulomb rule, the mean
        // sizes, the repulsive rolling load or a foreign start bed each move the rate
        // (docs/dem.md), so each must show, and none may show on the default case.
        let base = HopperCase::representative("B", 63.0, 28.0, 1);
        let plain = provenance_case(&request(base.clone()), 100);
        assert!(plain.starts_with("periodic slice 120 mm"), "{plain}");
        let changed = HopperCase {
            slice: 0.5,
            end_walls: true,
            apron: 0.003,
            gate: 0.39,
            coulomb_limit: CoulombLimit::Spring,
            sizes: PelletSizes::Mean,
            rolling_load: RollingLoad::Repulsive,
            wall_surface_energy: 0.22,
            contact_damping: crate::contact::ContactDamping::Effective,
            damping_tension: crate::contact::DampingTension::Clamp,
            start_bed: Some(StartBed {
                path: "bed.dump".into(),
                sha256: "ab12".into(),
            }),
            ..base
        };
        let text = provenance_case(&request(changed), 100);
        for want in [
            "walled section (steel end walls) 500 mm of the 500 mm trough",
            "a 3 mm steel apron",
            "a gate opening 390 mm long",
            "tangential spring alone",
            "mean size",
            "repulsive JKR force",
            "bed.dump (SHA-256 ab12)",
            "pellet-steel surface energy 0.22 J/m2",
            "damping on the effective mass",
            "clamped at 0",
        ] {
            assert!(text.contains(want), "missing {want:?} in {text}");
            assert!(
                !plain.contains(want),
                "{want:?} in the default case: {plain}"
            );
        }
        assert!(!text.contains("periodic"), "{text}");
    }

    /// Files under `dir`, recursively (what a refused request must not have written).
    fn files_under(dir: &Path) -> Vec<PathBuf> {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return vec![];
        };
        rd.flatten()
            .flat_map(|e| {
                let p = e.path();
                if p.is_dir() { files_under(&p) } else { vec![p] }
            })
            .collect()
    }

    #[test]
    fn a_request_that_cannot_make_a_table_is_refused_before_any_case_runs() {
        // Each of these used to be found only after every case had run (an unknown class
        // failed alone while the others ran; a duplicate opening was refused by the table's
        // validation at the end), or never (a slope of 0 spun in the fill for ever).
        let dir = tempfile::tempdir().unwrap();
        let tiny = |classes: &[&str], baffles: &[f64]| RatesRequest {
            replicates: 1,
            ..RatesRequest::new(classes, baffles, table_dozen(1))
        };
        let with_slope = |slope_deg: f64| RatesRequest {
            slope_deg,
            ..tiny(&["C"], &[34.0])
        };
        // A user's bin whose first facet has two vertices (kept outside the cache dir).
        let stl_dir = tempfile::tempdir().unwrap();
        let f = stl_dir.path().join("two.stl");
        std::fs::write(
            &f,
            "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\n\
             endfacet\nendsolid t\n",
        )
        .unwrap();
        let stl = RatesRequest {
            template: HopperCase {
                bin_stl: Some(hopper::BinStl::from_file(&f, 1e-3).unwrap()),
                ..table_dozen(1)
            },
            ..tiny(&["C"], &[34.0])
        };
        let arm = RatesRequest {
            template: HopperCase {
                rolling_arm: crate::contact::RollingArm::Body,
                ..table_dozen(1)
            },
            ..tiny(&["C"], &[34.0])
        };
        for (req, needle) in [
            (tiny(&["Z", "C"], &[34.0]), "unknown pellet class `Z`"),
            (tiny(&["C", "B", "C"], &[34.0]), "class C is given twice"),
            (tiny(&["C"], &[34.0, 30.0, 34.0]), "34 mm is given twice"),
            (
                tiny(&["C"], &[34.0, 34.0002]),
                "openings 34 and 34.0002 mm (--baffle-mm) lie in the same micrometre",
            ),
            (tiny(&["C"], &[34.0, f64::NAN]), "opening NaN mm"),
            (tiny(&["C"], &[-2.0]), "opening -2 mm"),
            (tiny(&["C"], &[f64::INFINITY]), "opening inf mm"),
            (tiny(&[], &[34.0]), "at least one class"),
            (
                RatesRequest {
                    replicates: 0,
                    ..tiny(&["C"], &[34.0])
                },
                "--replicates must be at least 1",
            ),
            (
                RatesRequest {
                    seed: u64::MAX,
                    replicates: 2,
                    ..tiny(&["C"], &[34.0])
                },
                "past the largest seed",
            ),
            (with_slope(0.0), "--slope-deg"),
            (with_slope(f64::NAN), "got NaN"),
            (with_slope(-63.0), "got -63"),
            (with_slope(90.0), "got 90"),
            (with_slope(120.0), "got 120"),
            (arm, "--rolling-arm body"),
            (stl, "line 6: the loop of line 3 has 2 vertices"),
        ] {
            let e = compute(&req, Some(dir.path()), false)
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{needle:?}: {e}");
            assert!(
                files_under(dir.path()).is_empty(),
                "{needle:?}: {:?}",
                files_under(dir.path())
            );
        }
    }

    /// `tris` (m) as an ASCII STL `name` in `dir`, read as a user's bin of 1 m per unit.
    fn user_bin(dir: &Path, name: &str, tris: &[Triangle]) -> hopper::BinStl {
        let f = dir.join(name);
        crate::mesh::write_stl(&f, "bin", tris).unwrap();
        hopper::BinStl::from_file(&f, 1.0).unwrap()
    }

    /// The stock walls of `case` moved by `shift` (m), as a user's bin `name` in `dir`.
    fn stock_bin(dir: &Path, name: &str, case: &HopperCase, shift: V3) -> hopper::BinStl {
        let walls = hopper::stock_walls(case, &material::MaterialDb::paper()).unwrap();
        let moved: Vec<Triangle> = walls
            .tris
            .iter()
            .map(|t| Triangle {
                a: t.a + shift,
                b: t.b + shift,
                c: t.c + shift,
                n: t.n,
            })
            .collect();
        user_bin(dir, name, &moved)
    }

    /// The two triangles of the quad `a b c d` (m).
    fn quad(a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]) -> Vec<Triangle> {
        let v = |p: [f64; 3]| V3::new(p[0], p[1], p[2]);
        [(a, b, c), (a, c, d)]
            .into_iter()
            .map(|(p, q, r)| Triangle::new(v(p), v(q), v(r)).unwrap())
            .collect()
    }

    /// `w`'s spheres lowered by `dz` (m) as a one-frame LIGGGHTS dump `name` in `dir` (the
    /// columns bench/liggghts/in.hopper writes), read as a settled bed.
    fn bed(dir: &Path, name: &str, w: &crate::World, slice: f64, dz: f64) -> StartBed {
        let lines: Vec<String> = (0..w.n_spheres())
            .map(|i| {
                let b = &w.bodies[w.sbody[i] as usize];
                let p = b.pos + b.q * w.local[i] - V3::new(0.0, 0.0, dz);
                format!(
                    "{} 1 {:.15e} {:.15e} {:.15e} {:.15e}",
                    i + 1,
                    p.x.rem_euclid(slice),
                    p.y,
                    p.z,
                    w.radius[i]
                )
            })
            .collect();
        let f = dir.join(name);
        std::fs::write(
            &f,
            format!(
                "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS pp ff ff\n0 \
                 {slice}\n0 1\n0 1\nITEM: ATOMS id type x y z radius\n{}\n",
                lines.len(),
                lines.join("\n")
            ),
        )
        .unwrap();
        StartBed::from_file(&f).unwrap()
    }

    #[test]
    fn a_request_whose_case_cannot_be_built_is_refused_before_any_case_runs() {
        // Each of these used to pass the request's check and fail only when its case was
        // built, in its turn in the table (hours in, while the table's other cases ran on),
        // with an error that did not say which case: a fill the bin cannot hold, a user's
        // STL bin that does not fit the slice or the gate, a random fill in a user's bin, a
        // settled bed that does not fit the case, a time step of 0. Now the check builds
        // every case's world (no step) and names the first case that cannot be built, with
        // the build's own error; nothing is computed or written.
        let db = material::MaterialDb::paper();
        let dir = tempfile::tempdir().unwrap();
        let files = tempfile::tempdir().unwrap();
        let fd = files.path();
        let dozen = table_dozen(1);
        let with = |classes: &[&str], template: HopperCase| RatesRequest {
            replicates: 2,
            seed: 3,
            ..RatesRequest::new(classes, &[30.0, 34.0], template)
        };
        let in_bin = |bin: hopper::BinStl| HopperCase {
            bin_stl: Some(bin),
            ..dozen.clone()
        };
        // The dozen pellets' slice is x ∈ [0, 40] mm (the walls must reach two pellet
        // lengths, some 35 mm, past either end: these reach 100 mm) and its bin y ∈ [200,
        // 250] mm (the gate plane), the gate floor at z = 0.
        let (x0, x1) = (-0.1, 0.14);
        let (yb, yg) = (0.2, 0.25);
        let stock = |name: &str, shift: V3| stock_bin(fd, name, &dozen, shift);
        // The dozen pellets as they are filled, as a bed (of class C's 12 pellets); and
        // raised 1 m, above the case's box.
        let (w, _, _) = hopper::build(&dozen, &db).unwrap();
        let settled = bed(fd, "bed.dump", &w, dozen.slice, 0.0);
        let high = bed(fd, "high.dump", &w, dozen.slice, -1.0);
        std::fs::write(fd.join("text.dump"), "a settled bed, not\n").unwrap();
        let text = StartBed::from_file(&fd.join("text.dump")).unwrap();
        let from = |bed: StartBed| HopperCase {
            start_bed: Some(bed),
            ..dozen.clone()
        };
        let roofed = {
            // A flat floor and back wall under a roof 1000 km up: no lattice cell is clear of
            // it, and the fill climbs layer by layer to its bound.
            let mut t = quad([x0, yb, 0.0], [x1, yb, 0.0], [x1, yg, 0.0], [x0, yg, 0.0]);
            t.extend(quad(
                [x0, yb, 0.0],
                [x0, yb, 0.3],
                [x1, yb, 0.3],
                [x1, yb, 0.0],
            ));
            t.extend(quad(
                [x0, yb, 1e6],
                [x1, yb, 1e6],
                [x1, yg, 1e6],
                [x0, yg, 1e6],
            ));
            user_bin(fd, "roofed.stl", &t)
        };
        // Walls slanting across the bin, every one vertical: nothing under the fill.
        let vertical = quad([x0, yb, 0.0], [x1, yg, 0.0], [x1, yg, 0.3], [x0, yb, 0.3]);
        // A floor that stops 10 mm short of the gate, closed by a vertical wall there.
        let mut short = quad(
            [x0, yb, 0.0],
            [x1, yb, 0.0],
            [x1, 0.24, 0.0],
            [x0, 0.24, 0.0],
        );
        short.extend(quad(
            [x0, 0.24, 0.0],
            [x1, yg, 0.0],
            [x1, yg, 0.3],
            [x0, 0.24, 0.3],
        ));
        // Two triangles, 2 m apart along the trough: their box covers the slice, no triangle
        // is near it.
        let far = [-1.0, 1.0].map(|x| {
            Triangle::new(
                V3::new(x, yb, 0.0),
                V3::new(x + 0.01, yg, 0.0),
                V3::new(x, yg, 0.0),
            )
            .unwrap()
        });
        let cases: Vec<(RatesRequest, &str, &str)> = vec![
            (
                with(
                    &["C"],
                    HopperCase {
                        fill_kg: 20.0,
                        ..dozen.clone()
                    },
                ),
                "class C at 30 mm, seed 3",
                "pellets does not fit above the bin",
            ),
            (
                // A bin 4 mm wide (--width-mm) holds no lattice cell at all.
                with(
                    &["C"],
                    HopperCase {
                        trunc_width: 0.004,
                        ..dozen.clone()
                    },
                ),
                "class C at 30 mm, seed 3",
                "fill of 12 pellets does not fit above the bin",
            ),
            (
                with(
                    &["C"],
                    HopperCase {
                        fill_kg: 20.0,
                        ..in_bin(stock("big.stl", V3::zeros()))
                    },
                ),
                "class C at 30 mm, seed 3",
                "pellets does not fit above the bin of",
            ),
            (
                with(&["C"], in_bin(roofed)),
                "class C at 30 mm, seed 3",
                "gave up after 100000 layers",
            ),
            (
                // The stock walls of class C's pad: too short for A's longer pellets.
                with(&["C", "A"], in_bin(stock("c.stl", V3::zeros()))),
                "class A at 30 mm, seed 3",
                "along x (the trough)",
            ),
            (
                with(&["C"], in_bin(stock("back.stl", V3::new(0.0, -0.01, 0.0)))),
                "class C at 30 mm, seed 3",
                "does not reach the gate plane",
            ),
            (
                with(&["C"], in_bin(stock("up.stl", V3::new(0.0, 0.0, 0.003)))),
                "class C at 30 mm, seed 3",
                "the floor at the gate",
            ),
            (
                with(&["C"], in_bin(user_bin(fd, "vertical.stl", &vertical))),
                "class C at 30 mm, seed 3",
                "no triangle under the fill region",
            ),
            (
                with(&["C"], in_bin(user_bin(fd, "short.stl", &short))),
                "class C at 30 mm, seed 3",
                "no floor under the gate",
            ),
            (
                with(&["C"], in_bin(user_bin(fd, "far.stl", &far))),
                "class C at 30 mm, seed 3",
                "no triangles near the slice",
            ),
            (
                with(
                    &["C"],
                    HopperCase {
                        fill: hopper::FillOrientation::Random,
                        ..in_bin(stock("random.stl", V3::zeros()))
                    },
                ),
                "class C at 30 mm, seed 3",
                "--fill-orientation random needs the stock bin",
            ),
            (
                with(
                    &["C"],
                    HopperCase {
                        // A 30 mm slice of a 20 mm bin holds well under 0.5 kg.
                        fill: hopper::FillOrientation::Random,
                        slice: 0.03,
                        trunc_width: 0.02,
                        fill_kg: 0.5,
                        ..dozen.clone()
                    },
                ),
                "class C at 30 mm, seed 3",
                "random fill of 837 pellets does not fit above the bin",
            ),
            (
                // The dozen C pellets' bed for a table of C and B: B fills other pellets.
                with(&["C", "B"], from(settled)),
                "class B at 30 mm, seed 3",
                "it holds 12 pellets of 6 spheres",
            ),
            (
                with(&["C"], from(high)),
                "class C at 30 mm, seed 3",
                "lies outside the case's box",
            ),
            (
                with(&["C"], from(text)),
                "class C at 30 mm, seed 3",
                "no `ITEM: ATOMS` line",
            ),
            (
                with(
                    &["C"],
                    HopperCase {
                        dt_fraction: 0.0,
                        ..dozen.clone()
                    },
                ),
                "class C at 30 mm, seed 3",
                "time step 0 must be positive",
            ),
        ];
        // Every request tried (a list of what went wrong, not the first of it).
        let mut wrong = Vec::new();
        for (req, case, cause) in &cases {
            let t0 = std::time::Instant::now();
            let e = match compute(req, Some(dir.path()), false) {
                Ok(_) => "a table".to_string(),
                Err(e) => e.to_string(),
            };
            let secs = t0.elapsed().as_secs_f64();
            let written = files_under(dir.path());
            if !(e.contains(&format!("the case {case} cannot be built")) && e.contains(cause)) {
                wrong.push(format!("{cause:?}: refused as {e}"));
            }
            if !written.is_empty() {
                wrong.push(format!("{cause:?}: wrote {written:?}"));
            }
            // (Debug build: each is a build or two without a step; the slowest, the random
            // fill that climbs to the top of its region, about 2 s.)
            if secs > 30.0 {
                wrong.push(format!("{cause:?}: took {secs:.1} s"));
            }
            for f in written {
                std::fs::remove_file(f).unwrap();
            }
        }
        assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    }

    #[test]
    fn a_request_whose_cases_all_build_passes_the_check_at_once() {
        // The rate table's own request (15 cases x 3 replicates on the representative case,
        // 540 g in a 120 mm slice), a user's bin that is the stock bin's walls, a settled
        // bed of the case, and a random fill: each passes, in a fraction of what one case
        // costs (the lattice fill is counted, not drawn: hopper::preflight).
        let db = material::MaterialDb::paper();
        let files = tempfile::tempdir().unwrap();
        let dozen = table_dozen(1);
        let (w, _, _) = hopper::build(&dozen, &db).unwrap();
        let table = RatesRequest::new(
            &["A", "B", "C"],
            &[26.0, 28.0, 30.0, 32.0, 34.0],
            HopperCase::representative("A", 63.0, 28.0, 1),
        );
        let representative = HopperCase::representative("A", 63.0, 28.0, 1);
        let stl = RatesRequest {
            template: HopperCase {
                bin_stl: Some(stock_bin(
                    files.path(),
                    "a.stl",
                    &representative,
                    V3::zeros(),
                )),
                ..representative.clone()
            },
            ..table.clone()
        };
        let from_bed = RatesRequest {
            template: HopperCase {
                start_bed: Some(bed(files.path(), "bed.dump", &w, dozen.slice, 0.0)),
                ..dozen.clone()
            },
            ..RatesRequest::new(&["C"], &[30.0, 34.0], dozen.clone())
        };
        let random = RatesRequest {
            template: HopperCase {
                fill: hopper::FillOrientation::Random,
                ..dozen.clone()
            },
            ..RatesRequest::new(&["A", "B", "C"], &[30.0, 34.0], dozen.clone())
        };
        for (name, req) in [
            ("table", table),
            ("stl", stl),
            ("bed", from_bed),
            ("random", random),
        ] {
            let t0 = std::time::Instant::now();
            req.check().unwrap_or_else(|e| panic!("{name}: {e}"));
            // (Debug build.)
            assert!(
                t0.elapsed().as_secs_f64() < 5.0,
                "{name}: {:?}",
                t0.elapsed()
            );
        }
    }

    #[test]
    fn the_cache_directories_must_take_files_before_a_case_runs() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("afile");
        std::fs::write(&file, "").unwrap();
        let req = RatesRequest {
            replicates: 1,
            ..RatesRequest::new(&["C"], &[34.0], table_dozen(1))
        };
        // A cache under a plain file cannot be created: refused at once, naming it (the
        // case would otherwise run for seconds and fail when stored).
        let t0 = std::time::Instant::now();
        let e = compute(&req, Some(&file.join("cache")), false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("afile/cache: cannot write"), "{e}");
        assert!(t0.elapsed().as_secs_f64() < 1.0, "{:?}", t0.elapsed());
        // Nor can one in /proc, which reads as empty (so every case used to run first).
        let proc_cache = Path::new("/proc/nonexistent-dem-cache");
        let t0 = std::time::Instant::now();
        let e = compute(&req, Some(proc_cache), false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nonexistent-dem-cache: cannot write"), "{e}");
        assert!(t0.elapsed().as_secs_f64() < 1.0, "{:?}", t0.elapsed());
        // A writable one keeps no probe behind.
        let ok = dir.path().join("cache");
        probe_writable_dir(&ok).unwrap();
        CaseCache::new(&ok).probe().unwrap();
        assert!(files_under(&ok).is_empty(), "{:?}", files_under(&ok));
        assert!(ok.join("cases").is_dir());
    }

    #[test]
    fn the_output_file_must_be_writable_before_a_case_runs() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("afile");
        std::fs::write(&file, "kept").unwrap();
        // Under a plain file, or a directory: refused, naming the path.
        let e = check_output(&file.join("t.toml")).unwrap_err().to_string();
        assert!(e.contains("afile: cannot write"), "{e}");
        let e = check_output(dir.path()).unwrap_err().to_string();
        assert!(e.contains("cannot write") && e.contains("directory"), "{e}");
        // A new file in a new directory: checked on the nearest existing ancestor, and
        // nothing is left (the directory is made only when the table is written).
        let new = dir.path().join("sub/dir/t.toml");
        check_output(&new).unwrap();
        assert!(!dir.path().join("sub").exists());
        assert_eq!(files_under(dir.path()), std::slice::from_ref(&file));
        // ... but not under a plain file further up.
        let e = check_output(&file.join("sub/t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("afile: cannot write: not a directory"), "{e}");
        // Nor in an ancestor that takes no files (/proc), and nothing is made there.
        let e = check_output(Path::new("/proc/nonexistent-dem-out/t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("/proc: cannot write"), "{e}");
        // A new file in an existing directory is not left either.
        check_output(&dir.path().join("t.toml")).unwrap();
        assert_eq!(files_under(dir.path()), std::slice::from_ref(&file));
        // An existing file is left as it is.
        check_output(&file).unwrap();
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "kept");
    }

    #[test]
    fn the_default_cache_follows_the_xdg_base_directories() {
        let os = |s: &str| Some(std::ffi::OsString::from(s));
        assert_eq!(
            cache_dir_from(os("/x/cache"), os("/home/u")).unwrap(),
            Path::new("/x/cache/feedstation-dem")
        );
        assert_eq!(
            cache_dir_from(None, os("/home/u")).unwrap(),
            Path::new("/home/u/.cache/feedstation-dem")
        );
        // Empty or relative values are ignored, as the spec says.
        for xdg in [os(""), os("rel/cache")] {
            assert_eq!(
                cache_dir_from(xdg, os("/home/u")).unwrap(),
                Path::new("/home/u/.cache/feedstation-dem")
            );
        }
        // Neither: an error of its own that says what to set or give, never a path under the
        // working directory, and not a configuration's fault ("invalid configuration: ...").
        for (xdg, home) in [(None, None), (os(""), os("")), (os("c"), os("h"))] {
            let e = cache_dir_from(xdg, home).unwrap_err();
            assert!(matches!(e, DemError::NoCacheDir), "{e:?}");
            let e = e.to_string();
            for want in [
                "set one of them",
                "XDG_CACHE_HOME",
                "HOME",
                "--cache-dir DIR",
            ] {
                assert!(e.contains(want), "{want}: {e}");
            }
            assert!(!e.contains("invalid configuration"), "{e}");
        }
    }

    /// A terminal that keeps what is written to it.
    #[derive(Debug, Default, Clone)]
    struct Screen(std::sync::Arc<std::sync::Mutex<Vec<String>>>);

    impl indicatif::TermLike for Screen {
        fn width(&self) -> u16 {
            120
        }
        fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
            Ok(())
        }
        fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
            Ok(())
        }
        fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
            Ok(())
        }
        fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
            Ok(())
        }
        fn write_line(&self, s: &str) -> std::io::Result<()> {
            self.0.lock().unwrap().push(s.to_string());
            Ok(())
        }
        fn write_str(&self, s: &str) -> std::io::Result<()> {
            self.0.lock().unwrap().push(s.to_string());
            Ok(())
        }
        fn clear_line(&self) -> std::io::Result<()> {
            Ok(())
        }
        fn flush(&self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn on_a_terminal_a_failed_case_gets_its_line_above_the_bar() {
        // A fill far too large for the bin fails when the case is built; with a bar drawn on
        // a terminal that failure used to show nowhere until the table ended. (The request's
        // check refuses that case now, `hopper::preflight`: past the check, which
        // `compute_with_bar` leaves to its caller, it stands for any case failing in its
        // run.)
        let screen = Screen::default();
        let bar = indicatif::ProgressBar::with_draw_target(
            Some(1),
            indicatif::ProgressDrawTarget::term_like(Box::new(screen.clone())),
        );
        assert!(!bar.is_hidden());
        let req = RatesRequest {
            replicates: 1,
            seed: 7,
            ..RatesRequest::new(
                &["C"],
                &[34.0],
                HopperCase {
                    fill_kg: 20.0,
                    ..table_dozen(1)
                },
            )
        };
        let e = compute_with_bar(&req, None, true, |_| bar)
            .unwrap_err()
            .to_string();
        assert!(e.contains("does not fit"), "{e}");
        let lines = screen.0.lock().unwrap().clone();
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("[1/1] C 34 mm seed 7: failed: ")
                    && l.contains("does not fit")),
            "{lines:?}"
        );
    }

    #[test]
    fn cases_finishing_together_get_distinct_counts() {
        // Two jobs finishing at the same instant must not print the same [k/n]: the counts
        // handed out across threads are exactly hits+1 ..= hits+jobs, each once.
        let hits = 3;
        let counter = DoneCounter::starting_at(hits);
        let mut got: Vec<usize> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..8)
                .map(|_| s.spawn(|| (0..250).map(|_| counter.next()).collect::<Vec<_>>()))
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().expect("a counting thread panicked"))
                .collect()
        });
        got.sort_unstable();
        let want: Vec<usize> = (hits + 1..=hits + 8 * 250).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn a_case_line_says_the_case_and_its_rate_clog_or_error() {
        // Without a terminal the table's progress is a line per case: it must name the
        // case and say what came of it, since that log is all a user sees for hours.
        let c = HopperCase::representative("C", 63.0, 28.5, 2);
        let mut d = Discharge {
            rate_kg_s: 0.4741,
            slice_rate_kg_s: 0.114,
            flow_time_s: 1.2,
            flow_time_12kg_s: 25.3,
            clogged: false,
            mass_left_kg: 0.2,
            mass_total_kg: 0.54,
            // 0.114 kg/s in the slice over 1.2 s: 0.137 kg of 0.54 through.
            samples: (0..=60)
                .map(|k| (k as f64 * 0.02, k as f64 * 0.02 * 0.114))
                .collect(),
            spheres: 10,
            steps: 1,
            dt: 1e-5,
            wall_seconds: 212.4,
            stage_seconds: vec![],
            bed_top_mm: vec![],
            passed_by_x_g: vec![],
        };
        let flowing = case_line(3, 9, &c, &Ok(d.clone()));
        assert_eq!(flowing, "[3/9] C 28.5 mm seed 2: 0.474 kg/s (212 s)");
        // A bed drained before the steady window (from 0.15 s): no steady rate.
        let mut drained = d.clone();
        drained.samples = vec![(0.0, 0.0), (0.05, 0.3), (0.1, 0.5), (0.12, 0.52)];
        assert_eq!(
            case_line(3, 9, &c, &Ok(drained)),
            "[3/9] C 28.5 mm seed 2: no steady rate, drained before the window (mean over the \
             flow 0.474 kg/s) (212 s)"
        );
        d.clogged = true;
        d.rate_kg_s = 0.0;
        let clogged = case_line(4, 9, &c, &Ok(d));
        assert_eq!(
            clogged,
            "[4/9] C 28.5 mm seed 2: clogged, 200 g of 540 g left (212 s)"
        );
        let failed = case_line(5, 9, &c, &Err(DemError::Config("unknown class Z".into())));
        assert!(
            failed.starts_with("[5/9] C 28.5 mm seed 2: failed: "),
            "{failed}"
        );
        assert!(failed.contains('Z'), "{failed}");
    }

    #[test]
    fn a_flow_window_too_short_for_the_steady_rate_is_refused_before_any_case_runs() {
        // The reviewer's table (`--class B --baffle-mm 30 --fill-g 10 --width-mm 50
        // --max-flow-s 0.1`): its steady window would start at 0.15 s, after the 0.1 s flow
        // window had ended, and its one entry was the mean over the whole flow, written as a
        // steady rate. Refused now by the request's check, naming the option and the
        // shortest window for the 0.05 s stroke, with nothing computed or written.
        let dir = tempfile::tempdir().unwrap();
        let review = |max_flow_time: f64| RatesRequest {
            replicates: 1,
            ..RatesRequest::new(
                &["B"],
                &[30.0],
                HopperCase {
                    fill_kg: 0.01,
                    trunc_width: 0.05,
                    max_flow_time,
                    ..HopperCase::representative("B", 63.0, 30.0, 1)
                },
            )
        };
        // 0.05 + 0.1 + 3 x 0.02 s; 0.2 s would hold three samples only where the 0.02 s grid
        // falls on the window's start (`hopper::min_flow_time`).
        assert!((hopper::min_flow_time(0.05) - 0.21).abs() < 1e-12);
        for short in [0.1, 0.15, 0.2, 0.2099] {
            let t0 = std::time::Instant::now();
            let e = compute(&review(short), Some(dir.path()), false)
                .unwrap_err()
                .to_string();
            for want in [
                format!("--max-flow-s {short} s is too short"),
                "0.05 s baffle stroke (from 0.15 s)".into(),
                "at least 3 samples".into(),
                "give --max-flow-s 0.21 or more".into(),
            ] {
                assert!(e.contains(&want), "{short}: {want:?} in {e}");
            }
            assert!(
                files_under(dir.path()).is_empty(),
                "{:?}",
                files_under(dir.path())
            );
            // (A check without a build: no case's world is made for it.)
            assert!(t0.elapsed().as_secs_f64() < 1.0, "{:?}", t0.elapsed());
        }
        // The shortest window the message asks for passes (0.21 is not below
        // 0.21000000000000002), and so does the representative case's 1.5 s.
        review(0.21).check().unwrap();
        review(1.5).check().unwrap();
        // Another stroke, another shortest window: the dozen pellets' 0.02 s stroke and 0.12 s
        // window (a case for single discharges, whose steady window never opens).
        let e = RatesRequest::new(&["C"], &[34.0], HopperCase::dozen_pellets(1))
            .check()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--max-flow-s 0.12 s is too short")
                && e.contains("0.02 s baffle stroke (from 0.12 s)")
                && e.contains("give --max-flow-s 0.18 or more"),
            "{e}"
        );
        // NaN is no window (refused by the case's own check first).
        assert!(review(f64::NAN).check().is_err());
    }
}
