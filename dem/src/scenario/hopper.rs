//! Hopper discharge from the seed's stock bin: a periodic slice of the trough (x), the
//! parametric bin from θ and μ (y–z), six-sphere pellets drawn from pellets.csv, fill on a
//! lattice and settle, lift the baffle with a prescribed profile, and monitor the mass through
//! a 5 mm zone past the gate every 0.02 s. Reports the steady rate (scaled from the slice to
//! the 500 mm trough), the flow time, and clogging.

use crate::clump::{Rng, SEED_SPHERES, draw_rod};
use crate::contact::{CohesiveFriction, RollingModel};
use crate::material::MaterialDb;
use crate::mesh::{BinGeometry, Lift};
use crate::world::{Config, World};
use crate::{DemError, V3};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};

/// Trough length of the seed's bin (the slice rate is scaled to it).
pub const TROUGH_LENGTH: f64 = 0.5;
/// Sampling interval of the monitoring zone (the seed's data interval).
pub const SAMPLE_DT: f64 = 0.02;

/// One discharge case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HopperCase {
    pub class: String,
    pub slope_deg: f64,
    pub baffle_mm: f64,
    /// Thickness of the periodic slice along the trough, m.
    pub slice: f64,
    /// Width of bin kept next to the gate, m (≤ 0.25).
    pub trunc_width: f64,
    /// Mass of pellets filled into the slice, kg (the pellet count follows from the class's
    /// mean pellet mass).
    pub fill_kg: f64,
    /// Multiplier of both shear moduli (soft-particle choice).
    pub stiffness_scale: f64,
    /// The pellet surface energy is multiplied by `stiffness_scale^cohesion_exponent`
    /// (0.4: Washino's collisional scaling; 0: the pull-off force is kept; see
    /// [`super::pellet_pairs_scaled`]).
    pub cohesion_exponent: f64,
    /// Time step as a fraction of the Rayleigh step of the smallest sphere.
    pub dt_fraction: f64,
    /// Baffle stroke time, s.
    pub lift_time: f64,
    /// Longest simulated discharge after opening, s.
    pub max_flow_time: f64,
    /// JKR surface energy; `None` uses pellets.csv.
    pub surface_energy: Option<f64>,
    pub seed: u64,
    /// Spheres per pellet rod (the seed's six by default; omitted from the serialized case,
    /// and so from the rate cache key, when six).
    #[serde(default = "seed_spheres", skip_serializing_if = "is_seed_spheres")]
    pub spheres_per_pellet: usize,
    /// Normal force of the Coulomb limit of cohesive contacts (omitted when the default).
    #[serde(default, skip_serializing_if = "is_default_friction")]
    pub cohesive_friction: CohesiveFriction,
    /// Pellet orientations of the lattice fill (omitted when the default).
    #[serde(default, skip_serializing_if = "is_default_fill")]
    pub fill: FillOrientation,
}

/// How the lattice fill orients the pellets before they fall into the bin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FillOrientation {
    /// Layers alternate the pellet axis between x (along the trough, parallel to the gate)
    /// and y (towards the gate), ±3° of yaw noise: dense, so the column is short.
    #[default]
    Layered,
    /// Every pellet gets a uniformly random yaw in square cells of one pellet length (no
    /// preferred direction in the horizontal plane; the column is about 4x taller).
    RandomYaw,
}

fn is_default_fill(f: &FillOrientation) -> bool {
    *f == FillOrientation::default()
}

fn seed_spheres() -> usize {
    SEED_SPHERES
}

fn is_seed_spheres(n: &usize) -> bool {
    *n == SEED_SPHERES
}

fn is_default_friction(f: &CohesiveFriction) -> bool {
    *f == CohesiveFriction::default()
}

impl HopperCase {
    /// The representative case of the rate table (docs/dem.md explains each choice).
    pub fn representative(class: &str, slope_deg: f64, baffle_mm: f64, seed: u64) -> Self {
        HopperCase {
            class: class.to_string(),
            slope_deg,
            baffle_mm,
            slice: 0.04,
            trunc_width: 0.10,
            fill_kg: 0.18,
            stiffness_scale: 0.02,
            cohesion_exponent: 0.4,
            dt_fraction: 0.2,
            lift_time: 0.05,
            max_flow_time: 1.5,
            surface_energy: None,
            seed,
            spheres_per_pellet: SEED_SPHERES,
            cohesive_friction: CohesiveFriction::default(),
            fill: FillOrientation::default(),
        }
    }
}

/// Outcome of one discharge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Discharge {
    /// Steady rate scaled to the 500 mm trough, kg/s (0 when clogged).
    pub rate_kg_s: f64,
    /// Rate through the slice itself, kg/s.
    pub slice_rate_kg_s: f64,
    /// First to last pellet through the zone (this slice's bed), s.
    pub flow_time_s: f64,
    /// Time to discharge the seed's 12 kg at the steady rate, s.
    pub flow_time_12kg_s: f64,
    pub clogged: bool,
    /// Mass still above the gate at the end, kg.
    pub mass_left_kg: f64,
    pub mass_total_kg: f64,
    /// (time after opening, cumulative mass through the zone) every 0.02 s.
    pub samples: Vec<(f64, f64)>,
    pub spheres: usize,
    pub steps: u64,
    pub dt: f64,
    pub wall_seconds: f64,
    /// Seconds spent per pipeline stage.
    pub stage_seconds: Vec<(String, f64)>,
}

/// Builds the filled (unsettled) world; returns (world, baffle mesh index, geometry).
pub fn build(case: &HopperCase, db: &MaterialDb) -> Result<(World, usize, BinGeometry), DemError> {
    let class = db.class(&case.class)?;
    if !(case.baffle_mm > 0.0 && case.slice > 0.0 && case.trunc_width > 0.0 && case.fill_kg > 0.0) {
        return Err(DemError::Config(format!(
            "hopper case needs positive baffle, slice, width, fill: {case:?}"
        )));
    }
    let m_mean = class.solid.density * std::f64::consts::PI / 4.0
        * class.diameter_mean.powi(2)
        * class.length_mean;
    let pellets = (case.fill_kg / m_mean).round().max(1.0) as usize;
    let gamma = case.surface_energy.unwrap_or(class.surface_energy);
    let (mut pp, pw) = super::pellet_pairs_scaled(
        db,
        class,
        case.stiffness_scale,
        gamma,
        case.cohesion_exponent,
    );
    pp.cohesive_friction = case.cohesive_friction;
    let d_min = class.diameter_mean - 3.0 * class.diameter_sd;
    let dt = super::time_step(
        &class.solid,
        d_min / 2.0,
        case.stiffness_scale,
        case.dt_fraction,
    );
    let mut geo = BinGeometry::seed(case.slope_deg);
    geo.trunc_width = case.trunc_width.min(geo.width);
    let d_max = class.diameter_mean + 3.0 * class.diameter_sd;
    let l_max = class.length_mean + 3.0 * class.length_sd;
    let gap = 0.15 * d_max;
    let top = geo.long_wall();
    let mut cfg = Config::new(
        dt,
        V3::new(0.0, geo.back_y() - 0.01, -0.06),
        V3::new(case.slice, geo.width + geo.apron + 0.04, top + 0.4),
    );
    cfg.periodic_x = Some(case.slice);
    cfg.kill_z = -0.05;
    cfg.rolling = RollingModel::Directional;
    let mut w = World::new(cfg, 1, pp)?;
    let pad = 2.0 * l_max;
    let (bin, mut baffle) = geo.meshes(-pad, case.slice + pad);
    w.add_mesh(bin, vec![pw]);
    baffle.lift = Some(Lift {
        start: f64::INFINITY,
        duration: case.lift_time,
        distance: case.baffle_mm * 1e-3,
        dir: V3::z(),
    });
    let bi = w.add_mesh(baffle, vec![pw]);
    // Lattice fill: layers alternate the pellet axis between x (along the trough) and y.
    let mut rng = Rng::new(case.seed);
    let (yb, yg) = (geo.back_y(), geo.width);
    let mut placed = 0;
    let mut layer = 0usize;
    let cell_long = l_max + gap;
    let cell_short = d_max + gap;
    while placed < pellets {
        let z = d_max / 2.0 + gap + layer as f64 * cell_short;
        if z > top + 0.38 {
            return Err(DemError::Config(format!(
                "fill of {pellets} pellets does not fit above the bin"
            )));
        }
        let along_x = layer.is_multiple_of(2);
        let random = case.fill == FillOrientation::RandomYaw;
        let (cx, cy) = if random {
            (cell_long, cell_long)
        } else if along_x {
            (cell_long, cell_short)
        } else {
            (cell_short, cell_long)
        };
        let nx = (case.slice / cx).floor().max(1.0) as usize;
        let ny = ((yg - yb) / cy).floor() as usize;
        for iy in 0..ny {
            for ix in 0..nx {
                if placed >= pellets {
                    break;
                }
                let y = yb + (iy as f64 + 0.5) * cy;
                let x = (ix as f64 + 0.5) * (case.slice / nx as f64);
                let y_lo = y - cy / 2.0;
                if z < geo.floor_z(y_lo) + d_max / 2.0 + gap {
                    continue;
                }
                let c = draw_rod(class, &mut rng, case.spheres_per_pellet);
                let yaw = if random {
                    std::f64::consts::PI * rng.uniform()
                } else if along_x {
                    0.0
                } else {
                    std::f64::consts::FRAC_PI_2
                } + 0.1 * (rng.uniform() - 0.5);
                let q = UnitQuaternion::from_euler_angles(0.0, 0.05 * (rng.uniform() - 0.5), yaw);
                let v = V3::new(0.0, 0.0, -0.5);
                w.add_body(&c, 0, V3::new(x, y, z), q, v);
                placed += 1;
            }
        }
        layer += 1;
    }
    Ok((w, bi, geo))
}

/// Runs one case: settle, open, monitor; `threads` for the pipeline.
pub fn run(case: &HopperCase, threads: usize) -> Result<Discharge, DemError> {
    let t_wall = std::time::Instant::now();
    let db = MaterialDb::paper();
    let (mut w, baffle, geo) = build(case, &db)?;
    w.set_threads(threads)?;
    let every = ((SAMPLE_DT / w.cfg.dt).round() as u64).max(1);
    // Settle: until every pellet is slower than 5 cm/s, at most 1 s.
    super::settle(&mut w, 0.05, 1.0, every)?;
    let t_open = w.time;
    if let Some(l) = w.meshes[baffle].lift.as_mut() {
        l.start = t_open;
    }
    let y_zone = geo.width + 0.005;
    let mass_total: f64 = w.bodies.iter().filter(|b| b.active).map(|b| b.mass).sum();
    let mut passed = vec![false; w.bodies.len()];
    let mut first_pass: Option<f64> = None;
    let mut last_pass = 0.0;
    let mut samples = vec![(0.0, 0.0)];
    let mut cum = 0.0;
    let mut clogged = false;
    loop {
        w.run(every)?;
        let t = w.time - t_open;
        for (k, b) in w.bodies.iter().enumerate() {
            if !passed[k] && (!b.active || b.pos.y > y_zone) {
                passed[k] = true;
                cum += b.mass;
                first_pass.get_or_insert(t);
                last_pass = t;
            }
        }
        samples.push((t, cum));
        let left = mass_total - cum;
        if left < 0.05 * mass_total || t >= case.max_flow_time {
            break;
        }
        // Clogging: gate fully open, nothing through the zone for 0.3 s, mass left above.
        let stall = (0.3 / SAMPLE_DT).round() as usize;
        if t > case.lift_time + 0.3 && samples.len() > stall {
            let old = samples[samples.len() - 1 - stall].1;
            if cum - old < 1e-12 && left > 0.1 * mass_total {
                clogged = true;
                break;
            }
        }
    }
    let slice_rate = if clogged {
        0.0
    } else {
        steady_rate(&samples, case.lift_time, mass_total)
    };
    let rate = slice_rate * TROUGH_LENGTH / case.slice;
    Ok(Discharge {
        rate_kg_s: rate,
        slice_rate_kg_s: slice_rate,
        flow_time_s: first_pass.map(|f| last_pass - f).unwrap_or(0.0),
        flow_time_12kg_s: if rate > 0.0 {
            12.0 / rate
        } else {
            f64::INFINITY
        },
        clogged,
        mass_left_kg: mass_total - cum,
        mass_total_kg: mass_total,
        samples,
        spheres: w.n_spheres(),
        steps: w.steps,
        dt: w.cfg.dt,
        wall_seconds: t_wall.elapsed().as_secs_f64(),
        stage_seconds: w
            .counters
            .iter()
            .map(|c| (c.name.to_string(), c.seconds))
            .collect(),
    })
}

/// Steady rate: least-squares slope of the cumulative mass through the zone over the whole
/// flow after the baffle has finished lifting plus 0.1 s (the spill of the pile standing in
/// front of the gate), up to 80 % of the bed's mass.
///
/// (An earlier estimator fitted only the samples between 15 % and 65 % of the passed mass;
/// on these short, intermittent flows it picked single bursts and gave replicate SDs of
/// 30–100 %; docs/dem.md keeps its table for the record.)
pub fn steady_rate(samples: &[(f64, f64)], lift_time: f64, mass_total: f64) -> f64 {
    let t0 = lift_time + 0.1;
    let win: Vec<(f64, f64)> = samples
        .iter()
        .cloned()
        .filter(|s| s.0 >= t0 && s.1 <= 0.8 * mass_total)
        .collect();
    if win.len() >= 3 {
        super::wedge::slope(&win).max(0.0)
    } else {
        // Drained before the window: mean rate over the whole flow.
        let total = samples.last().map(|s| s.1).unwrap_or(0.0);
        let t_end = samples.last().map(|s| s.0).unwrap_or(1.0).max(1e-9);
        total / t_end
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fraction of pellets whose axis points within 45° of x, and the smallest surface gap
    /// between spheres of different pellets (bodies added at their fill positions).
    fn fill_stats(case: &HopperCase) -> (usize, f64, f64) {
        let db = MaterialDb::paper();
        let (w, _, _) = build(case, &db).unwrap();
        let near_x = w
            .bodies
            .iter()
            .filter(|b| (b.q * V3::x()).x.abs() > std::f64::consts::FRAC_1_SQRT_2)
            .count();
        let pos: Vec<V3> = (0..w.n_spheres())
            .map(|i| {
                let b = &w.bodies[w.sbody[i] as usize];
                b.pos + b.q * w.local[i]
            })
            .collect();
        let mut gap = f64::INFINITY;
        for i in 0..pos.len() {
            for j in i + 1..pos.len() {
                if w.sbody[i] != w.sbody[j] {
                    let mut d = pos[i] - pos[j];
                    d.x -= case.slice * (d.x / case.slice).round();
                    gap = gap.min(d.norm() - w.radius[i] - w.radius[j]);
                }
            }
        }
        (w.bodies.len(), near_x as f64 / w.bodies.len() as f64, gap)
    }

    #[test]
    fn both_fills_place_every_pellet_without_overlap_and_random_yaw_has_no_preferred_axis() {
        let mut case = HopperCase::representative("C", 63.0, 28.0, 3);
        case.fill_kg = 0.05;
        let (n0, fx0, gap0) = fill_stats(&case);
        case.fill = FillOrientation::RandomYaw;
        let (n1, fx1, gap1) = fill_stats(&case);
        assert_eq!(n0, n1);
        assert!(gap0 > 0.0 && gap1 > 0.0, "overlap at fill: {gap0} {gap1}");
        // Layered: every other layer along x (about half, by layer sizes). Random yaw: a
        // uniform yaw puts half the pellets within 45° of x; with ~80 pellets the binomial
        // SD is 0.056, so 0.5 ± 0.2 is 3.5 SD and cannot fail by chance.
        assert!((fx1 - 0.5).abs() < 0.2, "random yaw near x: {fx1}");
        assert!(fx0 > 0.0 && fx0 < 1.0, "layered near x: {fx0}");
    }
}
