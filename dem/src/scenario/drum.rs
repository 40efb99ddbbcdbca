//! Rotating drum: the dynamic angle of repose of a bed of pellets in a horizontal drum that
//! turns at a constant rate, a second test of the JKR surface energy beside the static heap
//! of [`super::repose`].
//!
//! The test, in a periodic slice along the drum's axis x (an endless drum: no end-wall
//! friction):
//! - a steel **drum** of radius `radius` about the axis (y, z) = (0, `radius`), so its bottom
//!   is at z = 0, as [`crate::mesh::drum`] facets with `lifters` radial ribs `lifter_height`
//!   high that keep the bed from slipping on the smooth steel (drums for this test are
//!   roughened or ribbed);
//! - a **lattice fill** of pellets along x in the drum's lower part, agitated like the heap's
//!   column (`repose::add_agitated`) so that it settles into a random packing;
//!   the case's pellets fill `fill` of the drum's volume at the class's bulk density;
//! - the drum turns right-handed about +x at `rpm` (its bottom moves towards +y, so the bed
//!   climbs on the +y side); the rolling torque at its wall resists a pellet's rotation
//!   relative to the wall's ([`WALL_ROLLING`]); after `spin_up_turns` the free surface is
//!   sampled every `sample_dt` for `measure_turns`;
//! - the **free surface** of a sample is the highest sphere top per bin of one pellet
//!   diameter across the drum ([`super::repose::surface_profile`]); a line is fitted first
//!   over the bins within [`FIRST_FIT`] of the drum's radius of the axis, then over the bins
//!   within [`FIT_FRACTION`] of the half-chord of the bed's surface (the segment of the
//!   drum's cross-section the bed fills) around the chord's midpoint for that angle, which
//!   leaves out the bed's corners against the wall, where the ribs carry pellets above it;
//! - the **dynamic angle** is the mean of the samples' angles; their SD and range say how
//!   much it avalanches (a slumping bed swings between the angle at which it fails and the
//!   one at which it stops), and the centre of mass's turn about the axis says whether the
//!   bed is carried at all (a bed that slips on the wall stays at the bottom, flat).
//!
//! [`calibrate`] fits γ to a target dynamic angle with the heap's regula falsi.
//!
//! Why a drum: the fixed-base heap's angle stops rising with γ above ≈ 0.1 J/m² (docs/dem.md,
//! sessions 12 and 13), because a cohesive heap grows cliffs instead of steeper flanks. A
//! drum's bed keeps shearing, so a cohesion that holds the bed at a steeper angle before it
//! avalanches shows in the angle it keeps.

use super::repose::{
    Calibration, Reading, Stop, add_agitated, calibrate_with, line_fit, surface_profile,
};
use super::{LATTICE_GAP, PelletModel};
use crate::clump::Rng;
use crate::material::MaterialDb;
use crate::mesh::{self, Spin};
use crate::rate_run::{CaseCache, key_digest};
use crate::world::{Config, World};
use crate::{DemError, V3};
use serde::{Deserialize, Serialize};
use statrs::statistics::{Data, OrderStatistics, Statistics};

/// The first fit of a sample takes the bins within this fraction of the radius of the axis.
pub const FIRST_FIT: f64 = 0.4;
/// The second fit takes the bins within this fraction of the surface's half-chord around the
/// chord's midpoint (in its horizontal projection).
pub const FIT_FRACTION: f64 = 0.6;
/// A fall of the sampled angle by at least this from its last peak is an avalanche, degrees
/// (above the rolling bed's sample-to-sample noise of 1–2°).
pub const AVALANCHE_DROP_DEG: f64 = 4.0;

/// A rotating-drum case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DrumCase {
    pub class: String,
    /// Inner radius of the drum, m.
    pub radius: f64,
    /// Periodic length along the axis, m.
    pub slice: f64,
    /// Fraction of the drum's volume the bed fills at the class's bulk density.
    pub fill: f64,
    /// Turns per minute.
    pub rpm: f64,
    /// Radial ribs on the drum's inside, evenly spaced, and their height, m.
    pub lifters: usize,
    pub lifter_height: f64,
    /// Flat facets of the drum's wall.
    pub facets: usize,
    /// Turns before the surface is sampled, and turns over which it is sampled.
    pub spin_up_turns: f64,
    pub measure_turns: f64,
    /// Interval between samples, s.
    pub sample_dt: f64,
    /// The pellet contact model (γ, stiffness, rolling form, pellet contacts, sliding
    /// friction), shared with the heap.
    #[serde(flatten)]
    pub model: PelletModel,
    pub seed: u64,
}

impl DrumCase {
    /// The drum scaled to the class's pellet length L: radius 6 L (a 12 L drum, 196 mm for
    /// class C), slice 4 L, 35 % full, 10 rpm (Froude number ω²R/g ≈ 0.01 for C: the rolling
    /// to slumping regime, far below cascading), 16 ribs one pellet diameter high, at the
    /// paper's stiffness with the large heap's rolling form and pellet contacts; 0.3 turns
    /// of spin-up (the bed reaches its angle within a fifth of a turn), then three turns
    /// sampled every 20 ms (the paper's output interval). A cohesive bed avalanches every
    /// 1–1.5 s, so a turn holds only about five avalanches, and the 90th percentile of one
    /// turn's samples scatters by about 1.5° (SD) from turn to turn of the same drum,
    /// 63 % of the 5 % band's half-width; three turns hold about fifteen (docs/dem.md,
    /// sessions 15 and 16). About 850 pellets for class C.
    pub fn standard(class: &str, surface_energy: f64, seed: u64) -> Result<Self, DemError> {
        let c = MaterialDb::paper().class(class)?.clone();
        Ok(DrumCase {
            class: class.into(),
            radius: 6.0 * c.length_mean,
            slice: 4.0 * c.length_mean,
            fill: 0.35,
            rpm: 10.0,
            lifters: 16,
            lifter_height: c.diameter_mean,
            facets: 96,
            spin_up_turns: 0.3,
            measure_turns: 3.0,
            sample_dt: 0.02,
            model: PelletModel::paper(surface_energy, 1.0),
            seed,
        })
    }

    /// Pellets that fill `fill` of the drum at the class's bulk density.
    pub fn pellets(&self) -> Result<usize, DemError> {
        let c = MaterialDb::paper().class(&self.class)?.clone();
        let volume = std::f64::consts::FRAC_PI_4 * c.diameter_mean.powi(2) * c.length_mean;
        let bed = self.fill * std::f64::consts::PI * self.radius.powi(2) * self.slice;
        Ok((bed * c.bulk_density / c.solid.density / volume).round() as usize)
    }
}

/// One sampled free surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub time: f64,
    /// Angle of the fitted surface above horizontal (positive when it rises towards +y).
    pub angle_deg: f64,
    pub r2: f64,
    pub bins: usize,
    /// Turn of the bed's centre of mass about the axis from the bottom, towards +y.
    pub com_deg: f64,
}

/// Measured drum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Drum {
    /// Mean of the samples' angles (the dynamic angle of repose).
    pub angle_deg: f64,
    /// SD, smallest and largest of the samples' angles.
    pub angle_sd_deg: f64,
    pub angle_min_deg: f64,
    pub angle_max_deg: f64,
    /// The 10th and 90th percentiles of the samples' angles (statrs' median-unbiased
    /// quantile): the lower and upper angle between which the bed swings ([`DrumReading`]).
    pub angle_p10_deg: f64,
    pub angle_p90_deg: f64,
    /// Avalanches seen: falls of the angle by at least [`AVALANCHE_DROP_DEG`] from a peak
    /// ([`avalanches`]); the mean angle at their start (the avalanche angle) and at their
    /// end (the rest angle), None without an avalanche.
    pub avalanches: usize,
    pub avalanche_angle_deg: Option<f64>,
    pub rest_angle_deg: Option<f64>,
    /// Mean R² of the samples' fits.
    pub r2_mean: f64,
    /// Mean turn of the bed's centre of mass about the axis, degrees.
    pub com_deg: f64,
    pub pellets: usize,
    pub samples: Vec<Sample>,
    /// (y, top height above the drum's bottom) of every bin of the last sample.
    pub profile: Vec<(f64, f64)>,
    /// Simulated time, s, and wall-clock time, s.
    pub sim_time: f64,
    pub wall_s: f64,
}

/// A drum run with the case that made it (what `dem drum` prints).
#[derive(Debug, Clone, Serialize)]
pub struct DrumRun {
    pub case: DrumCase,
    #[serde(flatten)]
    pub drum: Drum,
}

fn check(case: &DrumCase) -> Result<(), DemError> {
    case.model.check("drum")?;
    for (name, v) in [
        ("radius", case.radius),
        ("slice", case.slice),
        ("rpm", case.rpm),
        ("measure_turns", case.measure_turns),
        ("sample_dt", case.sample_dt),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(DemError::Config(format!(
                "drum case: {name} must be positive, got {v}"
            )));
        }
    }
    if !(case.fill.is_finite() && case.fill > 0.0 && case.fill < 0.5) {
        return Err(DemError::Config(format!(
            "drum case: fill must be in (0, 0.5) so that the bed's surface lies below the \
             axis, got {}",
            case.fill
        )));
    }
    let nonneg = [
        ("spin_up_turns", case.spin_up_turns),
        ("lifter_height", case.lifter_height),
    ];
    for (name, v) in nonneg {
        if !(v.is_finite() && v >= 0.0) {
            return Err(DemError::Config(format!(
                "drum case: {name} must be ≥ 0, got {v}"
            )));
        }
    }
    if case.lifter_height >= 0.5 * case.radius || case.facets < 12 {
        return Err(DemError::Config(format!(
            "drum case: need ribs lower than half the radius and at least 12 facets, got \
             {} m and {}",
            case.lifter_height, case.facets
        )));
    }
    // A rib per wall facet at most: more would stand closer together than the wall is
    // resolved (and a mistyped count of millions would allocate its triangles first).
    if case.lifters > case.facets {
        return Err(DemError::Config(format!(
            "drum case: at most one lifter per wall facet ({}), got {} lifters",
            case.facets, case.lifters
        )));
    }
    Ok(())
}

/// Which reading of a drum the calibration matches to its target (`dem drum --reading`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DrumReading {
    /// The mean of the samples' angles (the dynamic angle of repose).
    #[default]
    Mean,
    /// The 90th percentile of the samples' angles: the angle the bed reaches before it
    /// avalanches (defined also for a bed that rolls without avalanches).
    Upper,
}

impl DrumReading {
    pub fn of(self, d: &Drum) -> f64 {
        match self {
            DrumReading::Mean => d.angle_deg,
            DrumReading::Upper => d.angle_p90_deg,
        }
    }
}

/// The avalanches of an angle series: a zig-zag with threshold `drop`, so a peak is
/// recorded when the series has fallen `drop` below its highest value since the last
/// trough, and a trough when it has risen `drop` above its lowest since that peak. Returns
/// (the peaks, the troughs that followed them; the last avalanche's trough only once the
/// series has risen again by `drop`).
pub fn avalanches(angles: &[f64], drop: f64) -> (Vec<f64>, Vec<f64>) {
    let (mut peaks, mut troughs) = (Vec::new(), Vec::new());
    let Some(&first) = angles.first() else {
        return (peaks, troughs);
    };
    // Rising: tracking a peak; falling: tracking a trough after a recorded peak.
    let (mut rising, mut hi, mut lo) = (true, first, first);
    for &a in &angles[1..] {
        if rising {
            hi = hi.max(a);
            if a <= hi - drop {
                peaks.push(hi);
                rising = false;
                lo = a;
            }
        } else {
            lo = lo.min(a);
            if a >= lo + drop {
                troughs.push(lo);
                rising = true;
                hi = a;
            }
        }
    }
    (peaks, troughs)
}

/// Half-angle α/2 of the circular segment that holds `fill` of the circle's area:
/// `(α − sin α) / 2π = fill`, by bisection on α ∈ (0, 2π).
pub fn segment_half_angle(fill: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, std::f64::consts::TAU);
    for _ in 0..100 {
        let a = 0.5 * (lo + hi);
        if (a - a.sin()) / std::f64::consts::TAU < fill {
            lo = a;
        } else {
            hi = a;
        }
    }
    0.25 * (lo + hi)
}

/// Fits the bed's free surface in `profile` (y, top height above the drum's bottom) of a
/// drum of `radius` filled to `fill` (see the module's description). Returns (angle in
/// degrees, R², bins), or None when fewer than 4 bins fall in the fitted range.
pub fn fit_surface(profile: &[(f64, f64)], radius: f64, fill: f64) -> Option<(f64, f64, usize)> {
    let pick = |lo: f64, hi: f64| -> Vec<(f64, f64)> {
        profile
            .iter()
            .copied()
            .filter(|&(y, h)| y >= lo && y <= hi && h > 0.0)
            .collect()
    };
    let first = pick(-FIRST_FIT * radius, FIRST_FIT * radius);
    if first.len() < 4 {
        return None;
    }
    let theta = line_fit(&first).0.atan();
    // The bed's surface is a chord at distance d from the axis, half-length c; its midpoint
    // lies d below the axis along the surface's normal, so d sin θ towards the raised side.
    let half = segment_half_angle(fill);
    let (c, d) = (radius * half.sin(), radius * half.cos());
    let mid = d * theta.sin();
    let reach = FIT_FRACTION * c * theta.cos();
    let second = pick(mid - reach, mid + reach);
    if second.len() < 4 {
        return None;
    }
    let (k, _, r2, _) = line_fit(&second);
    Some((k.atan().to_degrees(), r2, second.len()))
}

/// Fills and settles the drum, turns it, samples and fits its bed's free surface.
pub fn run(case: &DrumCase, threads: usize) -> Result<Drum, DemError> {
    check(case)?;
    let t_wall = std::time::Instant::now();
    let db = MaterialDb::paper();
    let class = db.class(&case.class)?;
    let super::Bed {
        pp,
        pw,
        dt,
        l_max,
        d_max,
    } = super::bed("drum", &db, class, &case.model, case.slice)?;
    let r = case.radius;
    let p = V3::new;
    let margin = 0.02 + l_max;
    let mut cfg = Config::new(
        dt,
        p(0.0, -r - margin, -margin),
        p(case.slice, r + margin, 2.0 * r + margin),
    );
    cfg.periodic_x = Some(case.slice);
    case.model.configure(&mut cfg);
    // A pellet below the drum has left it (a gap in the facets): count it out.
    cfg.kill_z = -margin;
    let mut w = World::new(cfg, 1, pp)?;
    w.set_threads(threads)?;
    let centre = p(0.0, 0.0, r);
    let (x0, x1) = (-2.0 * l_max, case.slice + 2.0 * l_max);
    let drum = w.add_mesh(
        mesh::drum(
            centre,
            r,
            x0,
            x1,
            case.facets,
            case.lifters,
            case.lifter_height,
        ),
        vec![pw],
    );
    // The lattice: rods along x in cells of (l + gap) × (d + gap) × (d + gap), every cell of
    // the cross-section whose corners keep a clearance to the wall (and its ribs), filled
    // from the bottom row up.
    let gap = LATTICE_GAP * d_max;
    let cs = d_max + gap;
    let nx = (case.slice / (l_max + gap)).floor().max(1.0) as usize;
    let inner = r - case.lifter_height - gap;
    let rows = (2.0 * inner / cs).floor() as usize;
    let mut cells = Vec::new();
    for iz in 0..rows {
        let z = r - inner + (iz as f64 + 0.5) * cs;
        let dz = (z - r).abs() + 0.5 * cs;
        if dz >= inner {
            continue;
        }
        let half = (inner * inner - dz * dz).sqrt() - 0.5 * cs;
        let ny = ((2.0 * half) / cs).floor().max(0.0) as usize;
        for iy in 0..ny {
            cells.push((-(ny as f64) * cs / 2.0 + (iy as f64 + 0.5) * cs, z));
        }
    }
    let pellets = case.pellets()?;
    if cells.len() * nx < pellets {
        return Err(DemError::Config(format!(
            "drum case: the lattice holds {} pellets, fewer than the {pellets} of a {:.0} % \
             fill; lower the fill or widen the drum",
            cells.len() * nx,
            case.fill * 100.0
        )));
    }
    let mut rng = Rng::new(case.seed);
    let mut placed = 0;
    'fill: for &(y, z) in &cells {
        for ix in 0..nx {
            if placed == pellets {
                break 'fill;
            }
            let at = p((ix as f64 + 0.5) * case.slice / nx as f64, y, z);
            add_agitated(&mut w, class, &mut rng, at, 0.0);
            placed += 1;
        }
    }
    let every = 500;
    super::settle(&mut w, 0.02, 1.0, every)?;
    let rate = case.rpm * std::f64::consts::TAU / 60.0;
    w.meshes[drum].set_spin(Spin {
        centre,
        axis: p(1.0, 0.0, 0.0),
        rate,
        start: w.time,
    })?;
    let turn = std::f64::consts::TAU / rate;
    let steps = |t: f64| ((t / dt).round() as u64).max(1);
    w.run(steps(case.spin_up_turns * turn))?;
    let n_samples = ((case.measure_turns * turn / case.sample_dt).round() as usize).max(1);
    let per_sample = steps(case.sample_dt);
    let bin = class.diameter_mean;
    let mut samples = Vec::with_capacity(n_samples);
    let mut profile = Vec::new();
    for _ in 0..n_samples {
        w.run(per_sample)?;
        profile = surface_profile(&w, r, bin);
        let (mut my, mut mz, mut m) = (0.0, 0.0, 0.0);
        for b in w.bodies.iter().filter(|b| b.active) {
            my += b.mass * b.pos.y;
            mz += b.mass * b.pos.z;
            m += b.mass;
        }
        let com_deg = if m > 0.0 {
            (my / m).atan2(r - mz / m).to_degrees()
        } else {
            0.0
        };
        let Some((angle_deg, r2, bins)) = fit_surface(&profile, r, case.fill) else {
            return Err(DemError::Config(format!(
                "drum: the bed's surface has fewer than 4 bins in its fitted range at t = \
                 {:.3} s (class {}, γ = {} J/m², seed {}); profile (mm): {:.1?}",
                w.time,
                case.class,
                case.model.surface_energy,
                case.seed,
                profile
                    .iter()
                    .map(|q| (q.0 * 1e3, q.1 * 1e3))
                    .collect::<Vec<_>>()
            )));
        };
        samples.push(Sample {
            time: w.time,
            angle_deg,
            r2,
            bins,
            com_deg,
        });
    }
    let angles: Vec<f64> = samples.iter().map(|s| s.angle_deg).collect();
    let (peaks, troughs) = avalanches(&angles, AVALANCHE_DROP_DEG);
    let mean_of = |v: &[f64]| (!v.is_empty()).then(|| v.iter().mean());
    let mut order = Data::new(angles.clone());
    Ok(Drum {
        angle_deg: angles.iter().mean(),
        angle_sd_deg: if angles.len() > 1 {
            angles.iter().std_dev()
        } else {
            0.0
        },
        angle_min_deg: Statistics::min(angles.iter()),
        angle_max_deg: Statistics::max(angles.iter()),
        angle_p10_deg: order.quantile(0.1),
        angle_p90_deg: order.quantile(0.9),
        avalanches: peaks.len(),
        avalanche_angle_deg: mean_of(&peaks),
        rest_angle_deg: mean_of(&troughs),
        r2_mean: samples.iter().map(|s| s.r2).mean(),
        com_deg: samples.iter().map(|s| s.com_deg).mean(),
        pellets: w.bodies.iter().filter(|b| b.active).count(),
        samples,
        profile,
        sim_time: w.time,
        wall_s: t_wall.elapsed().as_secs_f64(),
    })
}

/// Which rotation the rolling torque at the drum's wall resists, as [`cache_key`] names it:
/// the sphere's relative to the spinning wall's (`ω − ω_wall`, both rolling forms). Before
/// (no name in the key) it was the sphere's own ω, which gave a pellet carried rigidly by
/// the wall the full rolling torque `μ_r F_n r`: such a drum is not served for this one.
pub const WALL_ROLLING: &str = "relative to the wall";

/// The name of `case`'s entry in a [`CaseCache`]: `drum-` and the [`key_digest`] of the
/// case's JSON with this module's fit and avalanche constants and the wall's rolling
/// reading ([`WALL_ROLLING`]), so a changed case, estimator or wall rolling makes a new
/// entry (the digest holds the engine's version, as the hopper's keys do, not its code).
pub fn cache_key(case: &DrumCase) -> String {
    let js = serde_json::to_string(case).unwrap_or_default();
    format!(
        "drum-{}",
        key_digest(&format!(
            "{js} fit {FIRST_FIT} {FIT_FRACTION} bins of one diameter; avalanche drop \
             {AVALANCHE_DROP_DEG}; wall rolling {WALL_ROLLING}"
        ))
    )
}

/// [`run`] through `cache` (none: always run): a drum stored under [`cache_key`] is
/// returned as it was measured (with its own wall time), a computed one is stored when it
/// finishes. The flag says whether it came from the cache.
pub fn run_cached(
    case: &DrumCase,
    threads: usize,
    cache: Option<&CaseCache>,
) -> Result<(Drum, bool), DemError> {
    let Some(cache) = cache else {
        return run(case, threads).map(|d| (d, false));
    };
    cache.load_or_compute(&cache.entry(&cache_key(case)), || run(case, threads))
}

/// Calibrates γ of `base` in [lo, hi] so that the drum's `reading` matches a target angle,
/// by the heap's regula falsi ([`calibrate_with`], stopping by `stop`) on drums run with
/// `threads`.
#[allow(clippy::too_many_arguments)] // the heap's calibrate's six, with the reading and the cache
pub fn calibrate(
    base: &DrumCase,
    reading: DrumReading,
    target_deg: f64,
    lo: f64,
    hi: f64,
    stop: Stop,
    threads: usize,
    cache: Option<&CaseCache>,
) -> Result<Calibration, DemError> {
    let mut f = |g: f64| {
        let mut case = base.clone();
        case.model.surface_energy = g;
        run_cached(&case, threads, cache).map(|(d, _)| Reading::Angle(reading.of(&d)))
    };
    calibrate_with(&mut f, target_deg, lo, hi, stop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_segment_and_the_surface_fit_follow_the_geometry() {
        // Half full: the chord is a diameter (α = π); a small segment's area is ≈ R² α³ / 12,
        // so its fraction of the circle ≈ α³ / 12π.
        assert!((segment_half_angle(0.5) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let a: f64 = 2.0 * segment_half_angle(1e-3);
        assert!((a.powi(3) / (12.0 * std::f64::consts::PI) / 1e-3 - 1.0).abs() < 0.01);
        // A straight surface at 35° through its chord's midpoint is fitted at 35°, with the
        // ribs' pellets against both walls (outside the fitted range) ignored.
        let (r, fill) = (0.1, 0.35);
        let theta = 35f64.to_radians();
        let d = r * segment_half_angle(fill).cos();
        let profile: Vec<(f64, f64)> = (0..40)
            .map(|k| {
                let y = -r + (k as f64 + 0.5) * 0.005;
                let h = r - d / theta.cos() + (y - 0.0) * theta.tan();
                let wall = r - (r * r - y * y).sqrt();
                let h = if y.abs() > 0.09 { r } else { h.max(wall) };
                (y, h)
            })
            .collect();
        let (angle, r2, bins) = fit_surface(&profile, r, fill).unwrap();
        assert!((angle - 35.0).abs() < 1e-6, "{angle}");
        assert!(r2 > 0.999 && bins >= 4);
    }

    #[test]
    fn avalanches_are_falls_of_at_least_the_threshold() {
        // Two slumps (50 → 30, 49 → 31) and noise of ±1° on a rising bed.
        let a = [
            30.0, 35.0, 40.0, 45.0, 50.0, 49.0, 40.0, 30.0, 31.0, 38.0, 44.0, 49.0, 48.0, 31.0,
            32.0, 33.0, 32.0, 34.0, 35.0,
        ];
        let (p, t) = avalanches(&a, 4.0);
        assert_eq!(p, vec![50.0, 49.0]);
        assert_eq!(t, vec![30.0, 31.0]);
        let noisy: Vec<f64> = (0..50)
            .map(|k| 40.0 + if k % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        assert_eq!(avalanches(&noisy, 4.0), (vec![], vec![]));
        assert_eq!(avalanches(&[], 4.0), (vec![], vec![]));
    }

    #[test]
    fn a_turning_drum_carries_its_bed_up_the_rising_side() {
        // A small soft drum of class C (radius 3 L, ×0.002 stiffness, no cohesion) turned at
        // 30 rpm: the bed must be carried towards +y (its centre of mass turns that way) and
        // its surface must rise towards +y. A drum whose wall velocity were ignored would
        // leave the bed flat at the bottom (angle and turn near 0).
        let base = DrumCase::standard("C", 0.0, 3).unwrap();
        let l = base.radius / 6.0;
        let case = DrumCase {
            radius: 3.0 * l,
            slice: 2.2 * l,
            rpm: 30.0,
            facets: 24,
            lifters: 6,
            model: PelletModel {
                stiffness_scale: 0.002,
                ..base.model.clone()
            },
            spin_up_turns: 0.15,
            measure_turns: 0.06,
            sample_dt: 0.04,
            ..base
        };
        // Through a case cache: computed and stored once, then served as it was measured.
        let dir = tempfile::tempdir().unwrap();
        let cache = CaseCache::new(dir.path());
        let (d, cached) = run_cached(&case, 1, Some(&cache)).unwrap();
        assert!(!cached);
        assert!(cache.entry(&cache_key(&case)).is_file());
        assert_eq!(
            run_cached(&case, 1, Some(&cache)).unwrap(),
            (d.clone(), true)
        );
        let other = DrumCase {
            seed: 4,
            ..case.clone()
        };
        assert_ne!(cache_key(&other), cache_key(&case));
        // A drum computed when the wall's rolling torque read the sphere's own ω (the key
        // without the wall rolling's name) is not this drum's entry.
        let js = serde_json::to_string(&case).unwrap();
        let before = format!(
            "drum-{}",
            key_digest(&format!(
                "{js} fit {FIRST_FIT} {FIT_FRACTION} bins of one diameter; avalanche drop \
                 {AVALANCHE_DROP_DEG}"
            ))
        );
        assert_ne!(before, cache_key(&case));
        eprintln!(
            "{} pellets, {:.1}° ± {:.1}, turn {:.1}°, {:.2} s simulated, {:.1} s wall",
            d.pellets, d.angle_deg, d.angle_sd_deg, d.com_deg, d.sim_time, d.wall_s
        );
        assert!(d.pellets > 50, "{d:?}");
        assert!(
            d.angle_deg > 15.0 && d.angle_deg < 75.0,
            "angle {:.1}° (samples {:?})",
            d.angle_deg,
            d.samples
        );
        assert!(d.com_deg > 5.0, "centre of mass turned {:.1}°", d.com_deg);
        // Bad input says which field.
        let bad = DrumCase { fill: 0.6, ..case };
        let e = run(&bad, 1).unwrap_err().to_string();
        assert!(e.contains("fill"), "{e}");
    }
}
