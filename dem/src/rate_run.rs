//! The `rates` computation: every (class, baffle, replicate) hopper case in parallel with a
//! progress bar, aggregated into a [`rates::RateTable`] with mean and SD per entry, clogged
//! entries marked, provenance (inputs hash, version, seed, case sizes), and a cache keyed by
//! the inputs hash.

use crate::DemError;
use crate::exec::Exec;
use crate::material;
use crate::scenario::hopper::{self, Discharge, HopperCase};
use rates::{Provenance, RateEntry, RateTable};
use sha2::Digest;
use std::path::{Path, PathBuf};

/// Name of the steady-rate estimator (part of the inputs hash, so a change of estimator
/// invalidates cached tables).
pub const ESTIMATOR: &str = "ls-slope t>=lift+0.1s to 80% of bed";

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

    /// SHA-256 over every input that determines the result: the cases, the material tables
    /// and the engine version.
    pub fn inputs_hash(&self) -> String {
        let mut h = sha2::Sha256::new();
        h.update(serde_json::to_string(&self.cases()).unwrap_or_default());
        h.update(material::PELLETS_CSV);
        h.update(material::MATERIALS_CSV);
        h.update(material::STEEL_CSV);
        h.update(env!("CARGO_PKG_VERSION"));
        h.update(ESTIMATOR);
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Default cache directory: `$XDG_CACHE_HOME/feedstation-dem`, else
/// `$CARGO_TARGET_DIR/dem-cache`, else `target/dem-cache`.
pub fn default_cache_dir() -> PathBuf {
    if let Some(x) = std::env::var_os("XDG_CACHE_HOME").filter(|x| !x.is_empty()) {
        return PathBuf::from(x).join("feedstation-dem");
    }
    if let Some(t) = std::env::var_os("CARGO_TARGET_DIR").filter(|x| !x.is_empty()) {
        return PathBuf::from(t).join("dem-cache");
    }
    PathBuf::from("target").join("dem-cache")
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
pub fn aggregate(req: &RatesRequest, results: &[Discharge]) -> Vec<RateEntry> {
    let mut out = Vec::new();
    let n = req.replicates as usize;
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
    out
}

/// The provenance's free-text case description: case sizes, stiffness and time-step
/// choices, the estimator, replicates, and the user's bin STL (path, SHA-256, unit) if any.
pub fn provenance_case(req: &RatesRequest, spheres: usize) -> String {
    let t = &req.template;
    format!(
        "periodic slice {:.0} mm of the 500 mm trough (rate scaled by 500/{:.0}); {}; {:.0} g of pellets ({}, up to {} spheres) per case; shear moduli x{}, surface energy x{}^{}{}; dt = {} of the Rayleigh step; baffle stroke {} s; steady rate = least-squares slope of the 0.02 s samples from 0.1 s after the baffle stroke to the end of the {:.1} s flow window; {} replicate(s) per entry, seeds {}..{}",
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

/// The non-default model choices of a case, each with a leading "; ".
fn model_text(t: &HopperCase) -> String {
    use crate::contact::CohesiveFriction;
    use crate::scenario::hopper::FillOrientation;
    let mut s = String::new();
    if let Some(g) = t.surface_energy {
        s += &format!("; surface energy {g} J/m2 in place of pellets.csv");
    }
    match t.cohesive_friction {
        CohesiveFriction::ThorntonYin => {}
        CohesiveFriction::Repulsive => s += "; cohesive Coulomb limit on the repulsive JKR force",
        CohesiveFriction::Net => s += "; cohesive Coulomb limit on the net normal force",
    }
    if t.fill == FillOrientation::RandomYaw {
        s += "; lattice fill with random yaw";
    }
    match t.rolling {
        crate::contact::RollingModel::Directional => {}
        crate::contact::RollingModel::Cdt => s += "; rolling friction cdt",
        crate::contact::RollingModel::None => s += "; no rolling friction",
    }
    s
}

/// Runs (or loads from the cache) the table. `cache` = None disables caching.
pub fn compute(
    req: &RatesRequest,
    cache: Option<&Path>,
    progress: bool,
) -> Result<(RateTable, Vec<Discharge>, bool), DemError> {
    let hash = req.inputs_hash();
    let cached = cache.map(|d| d.join(format!("rates-{hash}.toml")));
    let detail = cache.map(|d| d.join(format!("rates-{hash}.cases.json")));
    if let (Some(f), Some(dj)) = (&cached, &detail)
        && f.exists()
        && dj.exists()
    {
        let mut t = RateTable::load(f)?;
        t.provenance.command = req.command.clone();
        let text = std::fs::read_to_string(dj).map_err(|source| DemError::Io {
            path: dj.display().to_string(),
            source,
        })?;
        let cases: Vec<Discharge> =
            serde_json::from_str(&text).map_err(|e| DemError::Snapshot {
                path: dj.display().to_string(),
                problem: e.to_string(),
            })?;
        return Ok((t, cases, true));
    }
    let cases = req.cases();
    let bar = if progress {
        let b = indicatif::ProgressBar::new(cases.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} cases  {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let exec = Exec::with_threads(req.threads)?;
    let results: Vec<Result<Discharge, DemError>> = exec.run_jobs(cases.clone(), |c| {
        let r = hopper::run(&c, 1);
        bar.set_message(format!("last: {} {} mm", c.class, c.baffle_mm));
        bar.inc(1);
        r
    });
    bar.finish();
    let results: Vec<Discharge> = results.into_iter().collect::<Result<_, _>>()?;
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
        entries: aggregate(req, &results),
    };
    table.validate()?;
    if let (Some(f), Some(dj)) = (&cached, &detail) {
        if let Some(d) = f.parent() {
            std::fs::create_dir_all(d).map_err(|source| DemError::Io {
                path: d.display().to_string(),
                source,
            })?;
        }
        std::fs::write(f, table.to_toml_string()).map_err(|source| DemError::Io {
            path: f.display().to_string(),
            source,
        })?;
        let js = serde_json::to_string(&results).map_err(|e| DemError::Snapshot {
            path: dj.display().to_string(),
            problem: e.to_string(),
        })?;
        std::fs::write(dj, js).map_err(|source| DemError::Io {
            path: dj.display().to_string(),
            source,
        })?;
    }
    Ok((table, results, false))
}
