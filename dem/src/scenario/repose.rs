//! Angle of repose: a fixed-base heap formed by lifting the two retaining walls of a central
//! column of pellets, its free surface fitted on both flanks, and the calibration of the JKR
//! surface energy to a target angle within 5 % (the seed's procedure, paper section 3.1).
//!
//! The test, in a periodic slice along x (plane-strain heap, no side-wall friction):
//! - a steel **base plate** of finite width `2 b` (y in [−b, b]) with a **rim** of one pellet
//!   diameter at both edges, so the first layer cannot slide off and the heap's toe is fixed
//!   at the base edge; pellets that pass the rim fall and are removed below the plate. The
//!   angle of a fixed-base heap depends on the base width and the material, not on how far
//!   the toe runs out over a smooth floor (the earlier one-sided slump over a 300 mm floor
//!   spread out to 16°, because the toe kept sliding on steel);
//! - a **central column** of width `column_width` between two steel walls, filled by a
//!   lattice of pellets given a random start velocity and spin (so they settle into a
//!   random packing, not the crossed stack of the lattice, which stands like timber), holding
//!   more than the heap the base can carry (the excess flows off, so the heap's height is
//!   set by the angle, not by the amount poured);
//! - the two walls are **lifted** at `lift_speed` (the cylinder-lift test in a slice; slower
//!   than the free collapse `√(g H)` ≈ 1.2 m/s of the column so the walls meter the release),
//!   and the heap settles until every pellet is slower than 1 cm/s;
//! - the **free surface** is the highest sphere top per bin of one pellet diameter across
//!   the base (each bin spans the whole 40 mm slice, so it holds several pellets); each flank is fitted by least squares over the bins whose height is between
//!   [`FIT_LO`] and [`FIT_HI`] of the peak (the toe against the rim and the rounded crest,
//!   about one pellet length wide, are left out); the angle is the mean of the two flanks,
//!   and each flank's R² and RMS residual are reported.
//!
//! Stiffness and cohesion: `stiffness_scale` multiplies both shear moduli, and the pellet
//! surface energy is multiplied by `stiffness_scale^cohesion_exponent` (see
//! [`super::pellet_pairs_scaled`]). [`HeapCase::standard`] runs at ×0.1 with exponent 0 (the
//! JKR pull-off force `3 π γ R*`, which does not depend on E, is kept): a heap at rest is a
//! quasi-static balance of gravity, friction and pull-off forces, so the Bond number pull-off /
//! weight is what the angle should see. The paper's stiffness is `stiffness_scale = 1` (3.2×
//! the steps). Measured (docs/validation.md, "Angle of repose"): the reduction is **not**
//! valid for this heap: at s = 1 the column stands at γ = 0.15 J/m² where ×0.1 gives 36°,
//! and the cohesionless heap is 16° flatter; ×0.1 stays the default only because a curve at
//! s = 1 was not affordable.
//!
//! [`HeapCase::large`] is the same test scaled to the class's pellet length (base 15 L) at the
//! paper's stiffness: on class C its angle rises with γ up to ≈ 0.1 J/m² and then stays
//! flat (docs/dem.md, "The friction table read the other way round, smooth class-A rods, and a
//! large heap of class C").
//!
//! [`HeapMethod::Poured`] forms the heap on the same base by pouring instead (the funnel
//! method in a slice): layers of horizontal pellets are released one pellet length above
//! the heap's top from a stream two pellets wide, so the heap grows by avalanches down its
//! flanks rather than by the collapse of a column ([`HeapCase::poured`]).
//!
//! [`calibrate_with`] is regula falsi (Illinois) on the measured angle − target over a
//! bracket of γ. It accepts a heap within 5 % of the target (the seed's criterion) and stops
//! at the first one ([`Stop::seed`]) or, given a threshold at the reading's noise, goes on
//! until a heap is that close (a γ near the middle of the 5 % band, not at its edge); it
//! reports the γ band the evaluated heaps leave within 5 %. A heap steeper than
//! the test measures (a standing column, or one that kept nearly its whole column) is a
//! [`Reading::Steeper`], counted above the target and approached by bisection. [`band`]
//! gives the γ interval whose angles on a measured curve are within 5 % of the target,
//! which says whether the angle can identify γ at all.

use super::{LATTICE_GAP, PelletModel, largest_pellet};
use crate::clump::{Rng, draw_pellet};
use crate::material::MaterialDb;
use crate::mesh::{Lift, Mesh};
use crate::world::{Config, World};
use crate::{DemError, V3};
use nalgebra::UnitQuaternion;
use serde::Serialize;

/// Lower end of the fitted height range, as a fraction of the heap's peak height.
pub const FIT_LO: f64 = 0.15;
/// Upper end of the fitted height range, as a fraction of the heap's peak height.
pub const FIT_HI: f64 = 0.85;
/// Largest component of the random start velocity of the lattice pellets, m/s (the tips of
/// the rods move at up to twice this from the random spin).
pub const AGITATION_SPEED: f64 = 0.2;
/// Relative tolerance of the calibration (the seed's 5 %).
pub const TOLERANCE: f64 = 0.05;

/// A fixed-base heap case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeapCase {
    pub class: String,
    pub pellets: usize,
    /// Periodic length along x.
    pub slice: f64,
    /// Half-width b of the base plate (y in [−b, b]).
    pub base_half_width: f64,
    /// Height of the rim at both base edges.
    pub rim_height: f64,
    /// Width of the central column between the two retaining walls.
    pub column_width: f64,
    /// Speed at which both retaining walls are lifted, m/s.
    pub lift_speed: f64,
    /// The pellet contact model (γ, stiffness, rolling form, pellet contacts, sliding
    /// friction), shared with the drum.
    #[serde(flatten)]
    pub model: PelletModel,
    /// How the heap is formed: a lifted column ([`HeapMethod::Lifted`], the default) or
    /// poured from a narrow stream ([`HeapMethod::Poured`]).
    pub method: HeapMethod,
    pub seed: u64,
}

/// How a heap is formed on the fixed base (`dem repose --method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum HeapMethod {
    /// The column between the two walls (`column_width`) is settled and the walls are
    /// lifted at `lift_speed` (the cylinder-lift test in a slice).
    Lifted,
    /// The pellets are poured from a stream `column_width` wide centred over the base: one
    /// layer of horizontal pellets at a time, released [`POUR_DROP_LENGTHS`] pellet lengths
    /// above the heap's top under the stream, moving down at [`POUR_SPEED`] (the funnel
    /// method of ISO 4324 in a slice; the heap grows by avalanches on its flanks).
    Poured,
}

/// Drop height of a poured layer above the heap's top under the stream, in pellet lengths.
pub const POUR_DROP_LENGTHS: f64 = 1.0;
/// Downward speed of a poured layer at release, m/s.
pub const POUR_SPEED: f64 = 0.5;
/// A body slower than this counts as part of the heap when the pour finds the heap's top
/// (a released layer is faster from the start, [`POUR_SPEED`]), m/s.
pub const POUR_REST_SPEED: f64 = 0.3;

impl HeapCase {
    /// The documented heap of docs/validation.md: 1100 pellets, 40 mm slice, base 120 mm wide
    /// (7 pellet lengths of class A) with a 3.2 mm rim, 40 mm column (about 170 mm high
    /// once settled), walls lifted at 0.2 m/s, shear moduli × 0.1 with the pull-off force
    /// kept, the relative (`cdt`) rolling friction of the hopper's representative case
    /// (the figures of docs/validation.md were measured with the directional form:
    /// `--rolling directional`). About 800 pellets stay on the base; the rest flows off.
    pub fn standard(class: &str, surface_energy: f64, seed: u64) -> Self {
        HeapCase {
            class: class.into(),
            pellets: 1100,
            slice: 0.04,
            base_half_width: 0.06,
            rim_height: 3.2e-3,
            column_width: 0.04,
            lift_speed: 0.2,
            model: PelletModel::paper(surface_energy, 0.1),
            method: HeapMethod::Lifted,
            seed,
        }
    }

    /// A heap scaled to the class's pellet length L (the standard heap is 7 lengths of
    /// class A wide and 2.3 long, so its flanks are a few rods long and carry cliffs of
    /// interlocked rods): base 15 L wide with a rim of one pellet diameter, slice 5 L,
    /// column 8 L wide, at the paper's stiffness (`stiffness_scale` 1). The column holds
    /// 1.3 × the pellets of a [`LARGE_FILL_ANGLE_DEG`] heap on the base at the class's bulk
    /// density, so the heap's height is set by its angle up to that angle (a steeper heap
    /// keeps nearly the whole column and is flagged `content_limited`). Class C's heap is
    /// about 2300 pellets, class A's about 4.5 × that (with its smaller time step, ≈ 9× C's
    /// cost).
    pub fn large(class: &str, surface_energy: f64, seed: u64) -> Result<Self, DemError> {
        let db = MaterialDb::paper();
        let c = db.class(class)?;
        let l = c.length_mean;
        let b = 7.5 * l;
        let slice = 5.0 * l;
        let volume = std::f64::consts::FRAC_PI_4 * c.diameter_mean.powi(2) * l;
        let solid_fraction = c.bulk_density / c.solid.density;
        let heap_volume = b * b * LARGE_FILL_ANGLE_DEG.to_radians().tan() * slice;
        let pellets = (1.3 * heap_volume * solid_fraction / volume).ceil() as usize;
        Ok(HeapCase {
            pellets,
            slice,
            base_half_width: b,
            rim_height: c.diameter_mean,
            column_width: 8.0 * l,
            model: PelletModel::paper(surface_energy, 1.0),
            ..Self::standard(class, surface_energy, seed)
        })
    }

    /// The same heap poured ([`HeapMethod::Poured`]) from a stream two [`pour_cell`]s wide
    /// (two pellets across, at any yaw) instead of lifted from the column.
    pub fn poured(self) -> Result<Self, DemError> {
        let cell = pour_cell(MaterialDb::paper().class(&self.class)?);
        Ok(HeapCase {
            method: HeapMethod::Poured,
            column_width: 2.0 * cell,
            ..self
        })
    }
}

/// The heap angle whose volume [`HeapCase::large`] fills (with 30 % to spare).
pub const LARGE_FILL_ANGLE_DEG: f64 = 50.0;
/// A heap that keeps this fraction of the column's pellets on its base is limited by the
/// column's content (a heap at the fill angle keeps 1/1.3 ≈ 77 % of [`HeapCase::large`]'s).
pub const CONTENT_LIMIT: f64 = 0.95;

/// A heap with the case that formed it (what `dem repose` prints).
#[derive(Debug, Clone, Serialize)]
pub struct HeapRun {
    pub case: HeapCase,
    #[serde(flatten)]
    pub heap: Heap,
}

/// Straight-line fit of one flank.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlankFit {
    /// Angle of the fitted line above horizontal (positive when the flank rises to the crest).
    pub angle_deg: f64,
    pub r2: f64,
    /// RMS of the height residuals, m.
    pub rms: f64,
    pub bins: usize,
}

/// Measured heap.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Heap {
    /// Mean of the two flank angles.
    pub angle_deg: f64,
    pub left: FlankFit,
    pub right: FlankFit,
    /// Peak height above the base plate, m.
    pub height: f64,
    /// The fixed-base cone angle atan(H / b): H the mean height of the highest bins that
    /// span one pellet length (the crest, less one bin's noise), b the base's half-width. A
    /// second reading of the same heap, which sees its height and not its flanks' shape.
    pub cone_angle_deg: f64,
    /// Pellets left on the base.
    pub pellets_on_base: usize,
    /// The heap kept at least [`CONTENT_LIMIT`] of the column's pellets: it shed almost
    /// nothing, so its height (and perhaps its flanks) were set by how much the column
    /// held, not by its angle. [`reading`] gives it no angle ([`Reading::Steeper`]).
    pub content_limited: bool,
    /// (y, top height above the base) of every bin.
    pub profile: Vec<(f64, f64)>,
    /// Simulated time, s, and wall-clock time, s.
    pub sim_time: f64,
    pub wall_s: f64,
}

/// The fixed-base cone angle of a profile binned at `bin` over a base of half-width `b`:
/// atan(H / b), H the mean of the highest ⌈`crest` / `bin`⌉ bins.
pub fn cone_angle(profile: &[(f64, f64)], b: f64, crest: f64, bin: f64) -> f64 {
    let mut h: Vec<f64> = profile.iter().map(|q| q.1).collect();
    h.sort_by(|x, y| y.total_cmp(x));
    let n = ((crest / bin).ceil() as usize).clamp(1, h.len().max(1));
    let top = h.iter().take(n).sum::<f64>() / n as f64;
    (top / b).atan().to_degrees()
}

/// Least-squares line through `p`: (slope, intercept, R², RMS residual).
pub fn line_fit(p: &[(f64, f64)]) -> (f64, f64, f64, f64) {
    let n = p.len() as f64;
    if p.len() < 2 {
        return (0.0, p.first().map_or(0.0, |q| q.1), 0.0, 0.0);
    }
    let mx = p.iter().map(|q| q.0).sum::<f64>() / n;
    let my = p.iter().map(|q| q.1).sum::<f64>() / n;
    let sxy: f64 = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum();
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    let syy: f64 = p.iter().map(|q| (q.1 - my).powi(2)).sum();
    let k = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let c = my - k * mx;
    let ss_res: f64 = p.iter().map(|q| (q.1 - c - k * q.0).powi(2)).sum();
    let r2 = if syy > 0.0 { 1.0 - ss_res / syy } else { 0.0 };
    (k, c, r2, (ss_res / n).sqrt())
}

/// Fits both flanks of a heap profile (y, height above the base) centred on y = 0: bins with
/// y < 0 are the left flank, y > 0 the right one, each fitted between `lo` and `hi` of the
/// peak height. At least 4 bins per flank are required.
pub fn fit_flanks(
    profile: &[(f64, f64)],
    lo: f64,
    hi: f64,
) -> Result<(FlankFit, FlankFit), DemError> {
    let peak = profile.iter().map(|q| q.1).fold(0.0, f64::max);
    let flank = |left: bool| -> Result<FlankFit, DemError> {
        let p: Vec<(f64, f64)> = profile
            .iter()
            .copied()
            .filter(|&(y, h)| (y < 0.0) == left && y != 0.0 && h >= lo * peak && h <= hi * peak)
            .collect();
        if p.len() < 4 {
            return Err(DemError::Config(format!(
                "heap {} flank has {} bins between {:.0} % and {:.0} % of the peak ({:.1} mm); \
                 at least 4 are needed to fit a slope; profile (mm): {:.1?}",
                if left { "left" } else { "right" },
                p.len(),
                lo * 100.0,
                hi * 100.0,
                peak * 1e3,
                profile
                    .iter()
                    .map(|q| (q.0 * 1e3, q.1 * 1e3))
                    .collect::<Vec<_>>()
            )));
        }
        let (k, _, r2, rms) = line_fit(&p);
        let rise = if left { k } else { -k };
        Ok(FlankFit {
            angle_deg: rise.atan().to_degrees(),
            r2,
            rms,
            bins: p.len(),
        })
    };
    Ok((flank(true)?, flank(false)?))
}

/// Highest sphere top (above z = 0) per bin of width `bin` over y in [−b, b] of the active
/// bodies; bins without a sphere have height 0.
pub fn surface_profile(w: &World, b: f64, bin: f64) -> Vec<(f64, f64)> {
    let nb = ((2.0 * b / bin).round() as usize).max(1);
    let bin = 2.0 * b / nb as f64;
    let mut top = vec![0.0f64; nb];
    for (i, s) in w.sph.iter().enumerate() {
        if !w.bodies[w.sbody[i] as usize].active || s.pos.z < 0.0 {
            continue;
        }
        let k = ((s.pos.y + b) / bin).floor();
        if k >= 0.0 && (k as usize) < nb {
            top[k as usize] = top[k as usize].max(s.pos.z + w.radius[i]);
        }
    }
    top.iter()
        .enumerate()
        .map(|(k, &h)| (-b + (k as f64 + 0.5) * bin, h))
        .collect()
}

fn check(case: &HeapCase) -> Result<(), DemError> {
    case.model.check("heap")?;
    let pos = [
        ("slice", case.slice),
        ("base_half_width", case.base_half_width),
        ("column_width", case.column_width),
        ("lift_speed", case.lift_speed),
    ];
    for (name, v) in pos {
        if !(v.is_finite() && v > 0.0) {
            return Err(DemError::Config(format!(
                "heap case: {name} must be positive, got {v}"
            )));
        }
    }
    if !(case.rim_height.is_finite() && case.rim_height >= 0.0) {
        return Err(DemError::Config(format!(
            "heap case: rim_height must be ≥ 0, got {}",
            case.rim_height
        )));
    }
    if case.column_width > 2.0 * case.base_half_width {
        return Err(DemError::Config(format!(
            "heap case: column ({} m) wider than the base ({} m)",
            case.column_width,
            2.0 * case.base_half_width
        )));
    }
    Ok(())
}

/// Fills and settles the column, lifts both walls, lets the heap settle, fits it.
pub fn run(case: &HeapCase, threads: usize) -> Result<Heap, DemError> {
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
    } = super::bed("heap", &db, class, &case.model, case.slice)?;
    let b = case.base_half_width;
    let g = Sizes {
        l_max,
        d_max,
        gap: LATTICE_GAP * d_max,
        x0: -2.0 * l_max,
        x1: case.slice + 2.0 * l_max,
        dt,
    };
    let p = V3::new;
    let margin = 0.04 + l_max;
    // The box's height: the lifted column's lattice, or (poured) a 70° heap on the base
    // with a falling layer above it.
    let top = match case.method {
        HeapMethod::Lifted => column_lattice(case, &g)?.1 + 0.02,
        HeapMethod::Poured => b * 70f64.to_radians().tan() + 3.0 * l_max,
    };
    let mut cfg = Config::new(
        dt,
        p(0.0, -b - margin, -0.03),
        p(case.slice, b + margin, top),
    );
    cfg.periodic_x = Some(case.slice);
    case.model.configure(&mut cfg);
    cfg.kill_z = -0.02;
    let mut w = World::new(cfg, 1, pp)?;
    w.set_threads(threads)?;
    let (x0, x1) = (g.x0, g.x1);
    w.add_mesh(
        Mesh::quad(
            "base",
            p(x0, -b, 0.0),
            p(x1, -b, 0.0),
            p(x1, b, 0.0),
            p(x0, b, 0.0),
        ),
        vec![pw],
    );
    if case.rim_height > 0.0 {
        for (name, y) in [("rim-left", -b), ("rim-right", b)] {
            w.add_mesh(
                Mesh::quad(
                    name,
                    p(x0, y, 0.0),
                    p(x1, y, 0.0),
                    p(x1, y, case.rim_height),
                    p(x0, y, case.rim_height),
                ),
                vec![pw],
            );
        }
    }
    let mut rng = Rng::new(case.seed);
    let every = 500;
    // The settled column's top (a lifted heap higher than 0.8 of it still stands).
    let column_top = match case.method {
        HeapMethod::Lifted => Some(lift_column(&mut w, case, class, &g, pw, &mut rng, every)?),
        HeapMethod::Poured => {
            pour(&mut w, case, class, &g, &mut rng)?;
            None
        }
    };
    super::settle(&mut w, 0.01, 2.0, every)?;
    let profile = surface_profile(&w, b, class.diameter_mean);
    let peak = profile.iter().map(|q| q.1).fold(0.0, f64::max);
    if let Some(column_top) = column_top.filter(|&t| peak > 0.8 * t) {
        return Err(DemError::HeapStands(format!(
            "the column still stands {:.1} mm high after the walls were \
             lifted (settled column {:.1} mm; class {}, γ = {} J/m², stiffness × {}, seed {})",
            peak * 1e3,
            column_top * 1e3,
            case.class,
            case.model.surface_energy,
            case.model.stiffness_scale,
            case.seed
        )));
    }
    let (left, right) = fit_flanks(&profile, FIT_LO, FIT_HI)?;
    let cone_angle_deg = cone_angle(&profile, b, class.length_mean, class.diameter_mean);
    let pellets_on_base = w
        .bodies
        .iter()
        .filter(|q| q.active && q.pos.z > 0.0 && q.pos.y.abs() <= b)
        .count();
    Ok(Heap {
        angle_deg: 0.5 * (left.angle_deg + right.angle_deg),
        content_limited: pellets_on_base as f64 >= CONTENT_LIMIT * case.pellets as f64,
        cone_angle_deg,
        height: peak,
        left,
        right,
        pellets_on_base,
        profile,
        sim_time: w.time,
        wall_s: t_wall.elapsed().as_secs_f64(),
    })
}

/// Sizes of a heap case's pellets and slice that forming the heap needs.
struct Sizes {
    /// Largest pellet length and diameter (mean + 3 SD).
    l_max: f64,
    d_max: f64,
    /// Clearance between lattice cells.
    gap: f64,
    /// Extent of the walls along x (the slice and two pellet lengths either side).
    x0: f64,
    x1: f64,
    dt: f64,
}

/// Pellets per lattice layer (along x, across y) of the lifted column: layers alternately
/// along x and along y.
fn column_layer(case: &HeapCase, g: &Sizes, layer: usize) -> (usize, usize) {
    let (cl, cs) = (g.l_max + g.gap, g.d_max + g.gap);
    if layer.is_multiple_of(2) {
        (
            (case.slice / cl).floor().max(1.0) as usize,
            (case.column_width / cs).floor() as usize,
        )
    } else {
        (
            (case.slice / cs).floor().max(1.0) as usize,
            (case.column_width / cl).floor() as usize,
        )
    }
}

/// The lifted column's lattice layers that hold `case.pellets`, and the height of its walls
/// (the lattice with a clearance above).
fn column_lattice(case: &HeapCase, g: &Sizes) -> Result<(usize, f64), DemError> {
    let (mut layers, mut n) = (0usize, 0usize);
    while n < case.pellets {
        let (nx, ny) = column_layer(case, g, layers);
        if nx * ny == 0 {
            return Err(DemError::Config(format!(
                "heap case: column {} m narrower than a pellet",
                case.column_width
            )));
        }
        n += nx * ny;
        layers += 1;
    }
    Ok((layers, g.gap + layers as f64 * (g.d_max + g.gap) + g.d_max))
}

/// Adds one pellet of `class` at `at`, lying horizontally at `yaw` ± 0.05 rad, with a random
/// start velocity (each component up to [`AGITATION_SPEED`]) and spin (up to twice that at
/// its tips): lattice rods collide with their neighbours at once and settle into a random
/// packing instead of the crossed stack of the lattice, which stands like timber. Returns
/// the body. Used by the heap's column and the drum's fill.
pub(super) fn add_agitated(
    w: &mut World,
    class: &crate::material::PelletClass,
    rng: &mut Rng,
    at: V3,
    yaw: f64,
) -> usize {
    let c = draw_pellet(class, rng);
    let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw + 0.1 * (rng.uniform() - 0.5));
    let mut rand3 = |scale: f64| {
        V3::new(
            scale * (2.0 * rng.uniform() - 1.0),
            scale * (2.0 * rng.uniform() - 1.0),
            scale * (2.0 * rng.uniform() - 1.0),
        )
    };
    let v = rand3(AGITATION_SPEED);
    let omega = rand3(2.0 * AGITATION_SPEED / class.length_mean * 2.0);
    let body = w.add_body(&c, 0, at, q, v);
    w.set_omega(body, omega);
    body
}

/// [`HeapMethod::Lifted`]: fills the column between two walls with a lattice of agitated
/// pellets, settles it, lifts both walls and removes them. Returns the settled column's top.
fn lift_column(
    w: &mut World,
    case: &HeapCase,
    class: &crate::material::PelletClass,
    g: &Sizes,
    pw: crate::contact::PairParams,
    rng: &mut Rng,
    every: u64,
) -> Result<f64, DemError> {
    let p = V3::new;
    let half = case.column_width / 2.0;
    let (layers, col_h) = column_lattice(case, g)?;
    let mut walls = Vec::new();
    for (name, y) in [("wall-left", -half), ("wall-right", half)] {
        walls.push(w.add_mesh(
            Mesh::quad(
                name,
                p(g.x0, y, 0.0),
                p(g.x1, y, 0.0),
                p(g.x1, y, col_h),
                p(g.x0, y, col_h),
            ),
            vec![pw],
        ));
    }
    let cs = g.d_max + g.gap;
    let mut placed = 0;
    for layer in 0..layers {
        let z = g.d_max / 2.0 + g.gap + layer as f64 * cs;
        let along_x = layer.is_multiple_of(2);
        let (nx, ny) = column_layer(case, g, layer);
        let cy = case.column_width / ny as f64;
        for iy in 0..ny {
            for ix in 0..nx {
                if placed == case.pellets {
                    break;
                }
                let yaw = if along_x {
                    0.0
                } else {
                    std::f64::consts::FRAC_PI_2
                };
                let at = p(
                    (ix as f64 + 0.5) * case.slice / nx as f64,
                    -half + (iy as f64 + 0.5) * cy,
                    z,
                );
                add_agitated(w, class, rng, at, yaw);
                placed += 1;
            }
        }
    }
    super::settle(w, 0.02, 1.0, every)?;
    let column_top = (0..w.sph.len())
        .filter(|&i| w.bodies[w.sbody[i] as usize].active)
        .map(|i| w.sph[i].pos.z + w.radius[i])
        .fold(0.0, f64::max);
    let lift_h = col_h + 0.01;
    for &m in &walls {
        w.meshes[m].lift = Some(Lift {
            start: w.time,
            duration: lift_h / case.lift_speed,
            distance: lift_h,
            dir: p(0.0, 0.0, 1.0),
        });
    }
    let n_lift = ((lift_h / case.lift_speed / g.dt).ceil() as u64).max(1);
    w.run(n_lift)?;
    for &m in &walls {
        w.disable_mesh(m);
    }
    Ok(column_top)
}

/// Side of the square lattice cell in which a poured pellet of the class may lie at any
/// yaw (its largest horizontal extent, the diagonal of length and diameter, plus the
/// lattice clearance), m.
pub fn pour_cell(class: &crate::material::PelletClass) -> f64 {
    let (l, d) = largest_pellet(class);
    l.hypot(d) + LATTICE_GAP * d
}

/// A pour gives up after more than this many layers in a row without a pellet placed (each
/// waits one layer's interval, so this is a stall of a few tenths of a second).
const POUR_MAX_EMPTY_LAYERS: usize = 30;

/// [`HeapMethod::Poured`]: releases layers of horizontal pellets at random yaw over the
/// stream (`column_width` wide, centred at y = 0), each [`POUR_DROP_LENGTHS`] above the
/// highest resting sphere under the stream, moving down at [`POUR_SPEED`], one layer each
/// time the previous one has fallen 1.5 layer thicknesses, until `case.pellets` are placed.
/// A cell whose pellet would overlap a sphere already there is left empty for that layer.
fn pour(
    w: &mut World,
    case: &HeapCase,
    class: &crate::material::PelletClass,
    g: &Sizes,
    rng: &mut Rng,
) -> Result<(), DemError> {
    let p = V3::new;
    let cell = pour_cell(class);
    let nx = (case.slice / cell).floor().max(1.0) as usize;
    let ny = (case.column_width / cell + 1e-9).floor() as usize;
    if ny == 0 {
        return Err(DemError::Config(format!(
            "heap case: pouring stream {:.1} mm narrower than one pellet cell ({:.1} mm)",
            case.column_width * 1e3,
            cell * 1e3
        )));
    }
    let gravity = w.cfg.gravity.norm();
    // Time for a layer released at POUR_SPEED to fall 1.5 of its thickness (horizontal rods).
    let fall = 1.5 * (g.d_max + g.gap);
    let interval = ((POUR_SPEED.powi(2) + 2.0 * gravity * fall).sqrt() - POUR_SPEED) / gravity;
    let steps = ((interval / g.dt).ceil() as u64).max(1);
    let reach = case.column_width / 2.0 + class.length_mean;
    let drop = POUR_DROP_LENGTHS * class.length_mean;
    let (mut placed, mut empty) = (0usize, 0usize);
    while placed < case.pellets {
        // The heap's top under the stream: resting bodies only (a falling layer is faster).
        let top = (0..w.sph.len())
            .filter(|&i| {
                let body = &w.bodies[w.sbody[i] as usize];
                body.active && body.vel.norm() < POUR_REST_SPEED && w.sph[i].pos.y.abs() <= reach
            })
            .map(|i| w.sph[i].pos.z + w.radius[i])
            .fold(0.0, f64::max);
        let z = top + drop + g.d_max / 2.0;
        let before = w.sph.len();
        let mut added = 0;
        for iy in 0..ny {
            for ix in 0..nx {
                if placed == case.pellets {
                    break;
                }
                let c = draw_pellet(class, rng);
                let q = UnitQuaternion::from_euler_angles(
                    0.0,
                    0.0,
                    std::f64::consts::PI * rng.uniform(),
                );
                let centre = p(
                    (ix as f64 + 0.5) * case.slice / nx as f64,
                    (iy as f64 + 0.5 - ny as f64 / 2.0) * cell,
                    z,
                );
                let clear = c.offsets.iter().zip(&c.radii).all(|(o, r)| {
                    let at = centre + q * o;
                    (0..before).all(|j| {
                        !w.bodies[w.sbody[j] as usize].active
                            || w.min_image(w.sph[j].pos - at).norm() >= r + w.radius[j] + g.gap
                    })
                });
                if clear {
                    w.add_body(&c, 0, centre, q, p(0.0, 0.0, -POUR_SPEED));
                    placed += 1;
                    added += 1;
                }
            }
        }
        empty = if added == 0 { empty + 1 } else { 0 };
        if empty > POUR_MAX_EMPTY_LAYERS {
            return Err(DemError::Config(format!(
                "heap pour: no pellet could be released for {empty} layers in a row \
                 ({placed} of {} placed; release height {:.1} mm above the base)",
                case.pellets,
                z * 1e3
            )));
        }
        w.run(steps)?;
    }
    Ok(())
}

/// One evaluated point of a calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalPoint {
    pub surface_energy: f64,
    /// The heap's angle; `None` when it was steeper than the test measures (see `steeper`).
    pub angle_deg: Option<f64>,
    /// Why the heap had no angle ([`Reading::Steeper`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub steeper: Option<String>,
}

/// When a calibration stops. A reading within [`TOLERANCE`] of the target is acceptable (the
/// seed's criterion); the calibration goes on until one is within `converge_deg` of it, or
/// until it has evaluated `max_iter` readings beyond the bracket's two ends, and then
/// returns the closest acceptable one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stop {
    /// Stop at the first reading this close to the target, degrees; at or above
    /// [`TOLERANCE`] × target (or `None`) the seed's rule: the first acceptable reading.
    /// Stopping at the first acceptable reading returns whichever γ of the band the
    /// iteration happens to land on first, often near an edge, where a reading's noise
    /// decides whether the γ lies inside the band at all (the slow drum test, session 17);
    /// a threshold at the reading's own noise returns a γ near the band's middle.
    pub converge_deg: Option<f64>,
    /// Readings beyond the two ends.
    pub max_iter: usize,
}

impl Stop {
    /// The seed's rule: the first reading within [`TOLERANCE`], in at most `max_iter`.
    pub fn seed(max_iter: usize) -> Stop {
        Stop {
            converge_deg: None,
            max_iter,
        }
    }
}

/// Result of a calibration: the accepted γ and its angle, and every heap evaluated in order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Calibration {
    pub surface_energy: f64,
    pub angle_deg: f64,
    pub target_deg: f64,
    /// The stopping rule it ran with.
    pub stop: Stop,
    /// Whether the accepted reading met `stop.converge_deg` (always, under the seed's rule);
    /// false when the iterations ran out and the closest acceptable reading was returned.
    pub converged: bool,
    /// The γ intervals on which the piecewise-linear curve through the evaluated readings is
    /// within [`TOLERANCE`] of the target ([`band`]): the γ that the seed's 5 % cannot tell
    /// from the accepted one, as far as the evaluated readings show.
    pub band: Vec<(f64, f64)>,
    pub evaluated: Vec<CalPoint>,
}

/// Regula falsi (Illinois variant) of γ in [lo, hi] on `angle(γ) − target`: evaluates both
/// ends, then the secant root of the current bracket, halving the weight of an end that is
/// kept twice, until a reading meets `stop` (an end may be that reading; see [`Stop`]).
/// A heap steeper than the test measures ([`Reading::Steeper`]) counts as above the target:
/// it may be the upper end of the bracket, and while an end has no angle the next γ is the
/// bracket's midpoint (bisection). Errors when the bracket's angles do not straddle the
/// target (unless an end is within [`TOLERANCE`]: it is returned), when its lower end is
/// already steeper than measurable, or when no reading came within [`TOLERANCE`] in
/// `stop.max_iter` beyond the two ends, naming the closest one.
pub fn calibrate_with(
    angle: &mut dyn FnMut(f64) -> Result<Reading, DemError>,
    target_deg: f64,
    lo: f64,
    hi: f64,
    stop: Stop,
) -> Result<Calibration, DemError> {
    if !(target_deg.is_finite() && target_deg > 0.0 && lo.is_finite() && hi > lo) {
        return Err(DemError::Config(format!(
            "calibration: need target > 0 and lo < hi, got target {target_deg}, [{lo}, {hi}]"
        )));
    }
    if let Some(c) = stop.converge_deg
        && !(c.is_finite() && c >= 0.0)
    {
        return Err(DemError::Config(format!(
            "calibration: the convergence threshold must be a finite angle >= 0, got {c}°"
        )));
    }
    let accept_deg = TOLERANCE * target_deg;
    let converge_deg = stop.converge_deg.map_or(accept_deg, |c| c.min(accept_deg));
    let mut evaluated = Vec::new();
    // The angle − target of a heap, None when steeper than measurable (counted above).
    let mut eval = |g: f64, ev: &mut Vec<CalPoint>| -> Result<Option<f64>, DemError> {
        let (a, steeper) = match angle(g)? {
            Reading::Angle(a) => (Some(a), None),
            Reading::Steeper(why) => (None, Some(why)),
        };
        ev.push(CalPoint {
            surface_energy: g,
            angle_deg: a,
            steeper,
        });
        Ok(a.map(|a| a - target_deg))
    };
    let converged = |f: f64| f.abs() <= converge_deg;
    // The calibration that accepts the reading at γ = g with angle − target f.
    let done = |g: f64, f: f64, conv: bool, ev: Vec<CalPoint>| {
        let pts: Vec<(f64, f64)> = ev
            .iter()
            .filter_map(|p| p.angle_deg.map(|a| (p.surface_energy, a)))
            .collect();
        Calibration {
            surface_energy: g,
            angle_deg: f + target_deg,
            target_deg,
            stop,
            converged: conv,
            band: band(&pts, target_deg, TOLERANCE),
            evaluated: ev,
        }
    };
    // The evaluated reading closest to the target (the first of equals), if acceptable:
    // what the calibration returns when it stops without converging.
    let closest = |ev: &[CalPoint]| {
        ev.iter()
            .filter_map(|p| p.angle_deg.map(|a| (p.surface_energy, a - target_deg)))
            .reduce(|x, y| if y.1.abs() < x.1.abs() { y } else { x })
    };
    let acceptable = |c: Option<(f64, f64)>| c.filter(|c| c.1.abs() <= accept_deg);
    let (mut a, mut b) = (lo, hi);
    let mut fa = eval(a, &mut evaluated)?;
    let mut fb = eval(b, &mut evaluated)?;
    let show = |f: Option<f64>| match f {
        Some(f) => format!("{:.2}°", f + target_deg),
        None => "steeper than the test measures".to_string(),
    };
    // An end that meets the threshold is the answer (the closer one if both do).
    if let Some((g, f)) = closest(&evaluated).filter(|&(_, f)| converged(f)) {
        return Ok(done(g, f, true, evaluated));
    }
    let Some(fa0) = fa else {
        return Err(DemError::Config(format!(
            "calibration: the bracket's lower end γ = {lo} is already steeper than the test \
             measures ({})",
            evaluated[0].steeper.as_deref().unwrap_or_default()
        )));
    };
    if fa0 > 0.0 || fb.is_some_and(|fb| fb < 0.0) {
        // An end within the seed's 5 % is still an answer, if not a converged one.
        if let Some((g, f)) = acceptable(closest(&evaluated)) {
            return Ok(done(g, f, false, evaluated));
        }
        return Err(DemError::Config(
            if fa0 > 0.0 && fb.is_some_and(|fb| fb < 0.0) {
                format!(
                    "calibration: the angle falls with γ across the bracket (γ = {lo}: {}, γ = \
                 {hi}: {}); cohesion should steepen a heap, so this heap cannot calibrate γ",
                    show(fa),
                    show(fb)
                )
            } else {
                format!(
                    "calibration: the target {target_deg:.2}° is not between the angles of the \
                 bracket (γ = {lo}: {}, γ = {hi}: {})",
                    show(fa),
                    show(fb)
                )
            },
        ));
    }
    let mut side = 0i8;
    for _ in 0..stop.max_iter {
        let g = match (fa, fb) {
            (Some(fa), Some(fb)) => (a * fb - b * fa) / (fb - fa),
            _ => 0.5 * (a + b),
        };
        let fg = eval(g, &mut evaluated)?;
        if let Some(f) = fg.filter(|&f| converged(f)) {
            return Ok(done(g, f, true, evaluated));
        }
        // The bracket's lower end is below the target: a heap above it (or steeper than
        // measurable) replaces the upper end.
        if fg.is_none_or(|fg| fg > 0.0) {
            // g replaces b; a kept twice in a row has its value halved (Illinois).
            b = g;
            fb = fg;
            if side == -1 {
                fa = fa.map(|f| 0.5 * f);
            }
            side = -1;
        } else {
            a = g;
            fa = fg;
            if side == 1 {
                fb = fb.map(|f| 0.5 * f);
            }
            side = 1;
        }
    }
    let best = closest(&evaluated);
    if let Some((g, f)) = acceptable(best) {
        return Ok(done(g, f, false, evaluated));
    }
    let (bg, bf) = best.unwrap_or((f64::NAN, f64::NAN));
    Err(DemError::Config(format!(
        "calibration did not reach {:.0} % in {} heaps after the ends; closest γ = {bg:.3} \
         J/m² at {:.2}° ({:+.1} % from {target_deg:.2}°)",
        TOLERANCE * 100.0,
        stop.max_iter,
        bf + target_deg,
        bf / target_deg * 100.0
    )))
}

/// Calibrates γ of `base` in [lo, hi] by [`calibrate_with`] on heaps run with `threads`.
pub fn calibrate(
    base: &HeapCase,
    target_deg: f64,
    lo: f64,
    hi: f64,
    stop: Stop,
    threads: usize,
) -> Result<Calibration, DemError> {
    let mut f = |g: f64| {
        let mut case = base.clone();
        case.model.surface_energy = g;
        let r = run(&case, threads);
        reading(r, g)
    };
    calibrate_with(&mut f, target_deg, lo, hi, stop)
}

/// What one heap says about the angle at a γ, for the calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Reading {
    /// A heap that shed its excess: its fitted angle, degrees.
    Angle(f64),
    /// Steeper than the test can measure: the column stood ([`DemError::HeapStands`]) or the
    /// heap kept nearly the whole column ([`Heap::content_limited`]), with the reason. The
    /// calibration counts it as above its target (so a target must be an angle the test
    /// can measure) and bisects towards it, having no value for a secant.
    Steeper(String),
}

/// The [`Reading`] of a heap run at surface energy `g`; other errors pass through.
pub fn reading(run: Result<Heap, DemError>, g: f64) -> Result<Reading, DemError> {
    match run {
        Ok(h) if h.content_limited => Ok(Reading::Steeper(format!(
            "the heap at γ = {g} J/m² kept {} pellets on its base, {:.0} % or more of the \
             column: its shape is the column's content, not its angle ({:.1}°)",
            h.pellets_on_base,
            CONTENT_LIMIT * 100.0,
            h.angle_deg
        ))),
        Ok(h) => Ok(Reading::Angle(h.angle_deg)),
        Err(DemError::HeapStands(why)) => Ok(Reading::Steeper(format!(
            "at γ = {g} J/m² the heap did not form: {why}"
        ))),
        Err(e) => Err(e),
    }
}

/// The γ intervals on which the piecewise-linear curve through `curve` (γ, angle), sorted by
/// γ, is within `tol` (relative) of `target_deg`.
pub fn band(curve: &[(f64, f64)], target_deg: f64, tol: f64) -> Vec<(f64, f64)> {
    let mut c = curve.to_vec();
    c.sort_by(|x, y| x.0.total_cmp(&y.0));
    let (lo_a, hi_a) = (target_deg * (1.0 - tol), target_deg * (1.0 + tol));
    let mut out: Vec<(f64, f64)> = Vec::new();
    let mut push = |s: f64, e: f64| match out.last_mut() {
        Some(last) if (last.1 - s).abs() <= 1e-12 => last.1 = e,
        _ => out.push((s, e)),
    };
    if c.len() == 1 {
        if (lo_a..=hi_a).contains(&c[0].1) {
            push(c[0].0, c[0].0);
        }
        return out;
    }
    for seg in c.windows(2) {
        let ((g0, a0), (g1, a1)) = (seg[0], seg[1]);
        // Parameter range t in [0, 1] where lo_a <= a0 + t (a1 - a0) <= hi_a.
        let (t0, t1) = if (a1 - a0).abs() < 1e-15 {
            if (lo_a..=hi_a).contains(&a0) {
                (0.0, 1.0)
            } else {
                continue;
            }
        } else {
            let u = (lo_a - a0) / (a1 - a0);
            let v = (hi_a - a0) / (a1 - a0);
            (u.min(v).max(0.0), u.max(v).min(1.0))
        };
        if t0 <= t1 {
            push(g0 + t0 * (g1 - g0), g0 + t1 * (g1 - g0));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The large heap is measured in the class's own pellet lengths, at the paper's
    /// stiffness, and its column holds a 50° heap on its base with 30 % to spare (the heap's
    /// cross-section b² tan 50° times the slice, at the class's bulk density).
    #[test]
    fn large_heap_scales_with_the_pellet_and_fills_a_50_degree_heap() {
        let db = MaterialDb::paper();
        for class in ["A", "B", "C"] {
            let c = db.class(class).unwrap();
            let h = HeapCase::large(class, 0.22, 3).unwrap();
            let l = c.length_mean;
            assert!((2.0 * h.base_half_width / l - 15.0).abs() < 1e-12, "{h:?}");
            assert!((h.slice / l - 5.0).abs() < 1e-12 && (h.column_width / l - 8.0).abs() < 1e-12);
            assert_eq!(
                (h.model.stiffness_scale, h.model.surface_energy, h.seed),
                (1.0, 0.22, 3)
            );
            assert_eq!(h.rim_height, c.diameter_mean);
            let bulk = h.pellets as f64 * std::f64::consts::FRAC_PI_4 * c.diameter_mean.powi(2) * l
                / (c.bulk_density / c.solid.density);
            let heap = h.base_half_width.powi(2) * 50f64.to_radians().tan() * h.slice;
            assert!(
                (1.3..1.31).contains(&(bulk / heap)),
                "{class}: {}",
                bulk / heap
            );
            check(&h).unwrap();
        }
        // Class C's coarse rods: about 2300 pellets; class A's fine ones about 4.5 × that.
        let (a, c) = (
            HeapCase::large("A", 0.15, 1).unwrap().pellets,
            HeapCase::large("C", 0.22, 1).unwrap().pellets,
        );
        assert!(
            (2200..2450).contains(&c) && (4.0..5.0).contains(&(a as f64 / c as f64)),
            "{a} {c}"
        );
        assert!(HeapCase::large("D", 0.1, 1).is_err());
        let mut bad = HeapCase::standard("A", 0.0, 1);
        bad.model.sliding_scale = [1.0, -0.5];
        assert!(
            check(&bad)
                .unwrap_err()
                .to_string()
                .contains("sliding_scale")
        );
    }

    /// A poured heap (soft, few pellets, so it runs in seconds): every pellet is released
    /// (none is refused as overlapping, none is launched off the wide base by an overlap at
    /// release), and the heap peaks under the stream with both flanks falling away from it.
    ///
    /// 80 pellets: a heap of 40 (three rods high) was too patchy to measure in 2 seeds of 40
    /// (a flank with fewer than 4 bins to fit) and had a flank below 5° in 5 more (down to
    /// 1.8°), so any change of the engine's last bits failed it about one time in six. Over
    /// seeds 1–40 with 80 pellets (session 42, revision 2): 39 heaps measured, flanks
    /// 6.97–37.4°, their mean 12.9–31.4°; one (seed 38) too patchy to fit. The checks (each
    /// flank falls away, their mean above 10°) then fail about one engine change in 40.
    #[test]
    fn a_poured_heap_releases_every_pellet_and_peaks_under_the_stream() {
        let mut c = HeapCase::standard("C", 0.0, 3).poured().unwrap();
        let cell = pour_cell(MaterialDb::paper().class("C").unwrap());
        assert_eq!(c.method, HeapMethod::Poured);
        assert!((c.column_width - 2.0 * cell).abs() < 1e-15);
        c.pellets = 80;
        c.slice = 2.0 * cell;
        c.base_half_width = 0.1;
        c.rim_height = 0.0;
        c.model.stiffness_scale = 0.01;
        let h = run(&c, 1).unwrap();
        assert_eq!(h.pellets_on_base, 80, "{h:?}");
        let (y_peak, peak) = h
            .profile
            .iter()
            .copied()
            .fold((0.0, 0.0), |m, q| if q.1 > m.1 { q } else { m });
        assert!(peak > 0.0 && (peak - h.height).abs() < 1e-12);
        let length = MaterialDb::paper().class("C").unwrap().length_mean;
        assert!(
            y_peak.abs() <= c.column_width / 2.0 + length,
            "peak at y = {y_peak} m: {h:?}"
        );
        assert!(h.left.angle_deg > 0.0 && h.right.angle_deg > 0.0, "{h:?}");
        assert!(h.angle_deg > 10.0, "{h:?}");
        // A stream narrower than one cell cannot release a pellet.
        c.column_width = 0.5 * cell;
        let e = run(&c, 1).unwrap_err().to_string();
        assert!(
            e.contains("pouring stream") && e.contains("narrower"),
            "{e}"
        );
    }

    /// A heap that kept nearly its whole column has no angle for the calibration, with the
    /// numbers that say why; one that shed its excess is measured.
    #[test]
    fn a_content_limited_heap_or_a_standing_column_reads_steeper_than_measurable() {
        let flank = FlankFit {
            angle_deg: 46.0,
            r2: 0.98,
            rms: 0.003,
            bins: 10,
        };
        let mut h = Heap {
            angle_deg: 46.0,
            left: flank.clone(),
            right: flank,
            height: 0.11,
            cone_angle_deg: 42.0,
            pellets_on_base: 2300,
            content_limited: true,
            profile: vec![],
            sim_time: 2.0,
            wall_s: 1.0,
        };
        let Reading::Steeper(e) = reading(Ok(h.clone()), 0.22).unwrap() else {
            panic!("a content-limited heap read as an angle");
        };
        assert!(
            e.contains("γ = 0.22") && e.contains("2300 pellets") && e.contains("95 %"),
            "{e}"
        );
        h.content_limited = false;
        assert_eq!(reading(Ok(h), 0.22).unwrap(), Reading::Angle(46.0));
        // A standing column is steeper than measurable; any other error stays an error.
        let stands = reading(Err(DemError::HeapStands("173 mm".into())), 0.5).unwrap();
        assert!(
            matches!(&stands, Reading::Steeper(w) if w.contains("γ = 0.5") && w.contains("173 mm"))
        );
        assert!(reading(Err(DemError::Config("x".into())), 0.5).is_err());
    }

    /// A synthetic symmetric heap of 30° on a 120 mm base, with a flat crest and the toe
    /// against the rim: both flanks must fit 30° exactly (R² = 1), and the fit range must
    /// exclude the crest and the toe.
    #[test]
    fn flank_fit_of_a_synthetic_heap_returns_its_angle() {
        let t = 30f64.to_radians().tan();
        let b = 0.06;
        let profile: Vec<(f64, f64)> = (0..25)
            .map(|k| {
                let y = -b + (k as f64 + 0.5) * 0.0048;
                // 2 mm toe plateau at the rim, cone of 30° truncated 5 mm below the apex.
                let h = ((b - y.abs()) * t).clamp(0.002, b * t - 0.005);
                (y, h)
            })
            .collect();
        // Its crest is truncated 5 mm below the apex: the cone angle sees that height.
        let cone = cone_angle(&profile, b, 0.0048, 0.0048);
        assert!(
            (cone - ((b * t - 0.005) / b).atan().to_degrees()).abs() < 1e-12,
            "{cone}"
        );
        let (l, r) = fit_flanks(&profile, FIT_LO, FIT_HI).unwrap();
        for f in [&l, &r] {
            assert!((f.angle_deg - 30.0).abs() < 1e-9, "{f:?}");
            assert!(f.r2 > 1.0 - 1e-12 && f.rms < 1e-12, "{f:?}");
            assert!(f.bins >= 4);
        }
    }

    /// A noisy profile: the fit's angle stays within the noise's effect and R² drops below 1.
    #[test]
    fn flank_fit_reports_quality_of_a_rough_surface() {
        let t = 25f64.to_radians().tan();
        let b = 0.06;
        let profile: Vec<(f64, f64)> = (0..25)
            .map(|k| {
                let y = -b + (k as f64 + 0.5) * 0.0048;
                // ±1 mm alternating roughness (a third of a pellet diameter).
                let n = if k % 2 == 0 { 1e-3 } else { -1e-3 };
                (y, ((b - y.abs()) * t + n).max(0.0))
            })
            .collect();
        let (l, r) = fit_flanks(&profile, FIT_LO, FIT_HI).unwrap();
        for f in [&l, &r] {
            // Alternating ±1 mm over ≥ 4 bins of 4.8 mm moves the slope by at most
            // ~2 mm / 15 mm lever, i.e. a few degrees; R² must show the roughness.
            assert!((f.angle_deg - 25.0).abs() < 5.0, "{f:?}");
            assert!(f.r2 < 1.0 && f.r2 > 0.8, "{f:?}");
            assert!((f.rms - 1e-3).abs() < 5e-4, "{f:?}");
        }
    }

    #[test]
    fn flat_profile_is_rejected_with_a_clear_error() {
        let profile: Vec<(f64, f64)> = (0..25).map(|k| (-0.06 + k as f64 * 0.005, 0.003)).collect();
        // All bins are at the peak height, i.e. above 85 % of it: no bins to fit.
        let e = fit_flanks(&profile, FIT_LO, FIT_HI).unwrap_err();
        assert!(e.to_string().contains("flank"), "{e}");
    }

    /// Regula falsi on a monotone synthetic curve (angle = 20° + 40° γ^0.7) recovers a γ
    /// whose angle is within 5 %, and the band of the curve contains it.
    #[test]
    fn calibration_recovers_gamma_on_a_synthetic_curve() {
        let curve = |g: f64| 20.0 + 40.0 * g.powf(0.7);
        let target = curve(0.15);
        let mut f = |g: f64| Ok(Reading::Angle(curve(g)));
        let c = calibrate_with(&mut f, target, 0.0, 0.5, Stop::seed(8)).unwrap();
        assert!((c.angle_deg / target - 1.0).abs() <= TOLERANCE);
        let pts: Vec<(f64, f64)> = (0..=50)
            .map(|i| i as f64 * 0.01)
            .map(|g| (g, curve(g)))
            .collect();
        let bd = band(&pts, target, TOLERANCE);
        assert_eq!(bd.len(), 1, "{bd:?}");
        assert!(bd[0].0 <= c.surface_energy && c.surface_energy <= bd[0].1);
        assert!(bd[0].0 > 0.0 && bd[0].1 < 0.5, "{bd:?}");
    }

    /// On the same curve, a threshold at 0.05° goes past the seed's first acceptable heap
    /// to the γ of the target (within 0.05° over the curve's slope there), while the seed's
    /// rule stops further off; both report the 5 % band of the heaps they evaluated.
    #[test]
    fn calibration_converges_past_the_first_acceptable_heap() {
        let curve = |g: f64| 20.0 + 40.0 * g.powf(0.7);
        let target = curve(0.15);
        let mut f = |g: f64| Ok(Reading::Angle(curve(g)));
        let seed = calibrate_with(&mut f, target, 0.0, 0.5, Stop::seed(8)).unwrap();
        let stop = Stop {
            converge_deg: Some(0.05),
            max_iter: 8,
        };
        let c = calibrate_with(&mut f, target, 0.0, 0.5, stop).unwrap();
        assert!(seed.converged && c.converged, "{seed:?} {c:?}");
        assert!((c.angle_deg - target).abs() <= 0.05, "{c:?}");
        // d angle / dγ = 28 γ^-0.3 ≈ 49°/(J/m²) at 0.15.
        assert!((c.surface_energy - 0.15).abs() <= 0.05 / 45.0, "{c:?}");
        assert!(
            (seed.surface_energy - 0.15).abs() > 10.0 * (c.surface_energy - 0.15).abs(),
            "the seed's rule should stop further off: {seed:?}"
        );
        assert!(c.evaluated.len() > seed.evaluated.len());
        for r in [&seed, &c] {
            assert_eq!(r.stop.max_iter, 8);
            assert_eq!(r.band.len(), 1, "{r:?}");
            assert!(r.band[0].0 <= r.surface_energy && r.surface_energy <= r.band[0].1);
        }
    }

    /// A threshold no reading meets: after `max_iter` the closest heap within 5 % is
    /// returned, marked not converged; none within 5 % is an error naming the closest.
    #[test]
    fn calibration_out_of_iterations_returns_the_closest_acceptable_heap() {
        // A step in the angle at γ = 0.2: no γ gives the target exactly.
        let curve = |g: f64| {
            if g < 0.2 {
                34.5 + 5.0 * g
            } else {
                36.6 + 5.0 * g
            }
        };
        let stop = Stop {
            converge_deg: Some(0.0),
            max_iter: 5,
        };
        let mut f = |g: f64| Ok(Reading::Angle(curve(g)));
        let target = 36.0;
        let c = calibrate_with(&mut f, target, 0.0, 0.5, stop).unwrap();
        assert!(!c.converged, "{c:?}");
        assert_eq!(c.evaluated.len(), 7);
        let best = c
            .evaluated
            .iter()
            .map(|p| (p.angle_deg.unwrap() - target).abs())
            .fold(f64::INFINITY, f64::min);
        assert_eq!((c.angle_deg - target).abs(), best);
        assert!((c.angle_deg / target - 1.0).abs() <= TOLERANCE);
        // With a wider step no heap comes within 5 % of 36°.
        let mut f = |g: f64| Ok(Reading::Angle(if g < 0.2 { 30.0 } else { 45.0 }));
        let e = calibrate_with(&mut f, target, 0.0, 0.5, stop).unwrap_err();
        assert!(e.to_string().contains("did not reach 5 % in 5"), "{e}");
    }

    /// The ends: one within 5 % but past the target is returned when the bracket does not
    /// straddle (converged under the seed's rule, not under a tighter threshold); a
    /// threshold that is not an angle is refused before any heap is run.
    #[test]
    fn calibration_ends_and_thresholds() {
        let mut f = |g: f64| Ok(Reading::Angle(37.0 + 10.0 * g));
        let seed = calibrate_with(&mut f, 36.0, 0.0, 0.5, Stop::seed(8)).unwrap();
        assert!(seed.converged && seed.surface_energy == 0.0, "{seed:?}");
        let stop = Stop {
            converge_deg: Some(0.5),
            max_iter: 8,
        };
        let c = calibrate_with(&mut f, 36.0, 0.0, 0.5, stop).unwrap();
        assert!(!c.converged && c.surface_energy == 0.0, "{c:?}");
        for bad in [f64::NAN, -1.0, f64::INFINITY] {
            let mut calls = 0;
            let mut f = |_: f64| {
                calls += 1;
                Ok(Reading::Angle(40.0))
            };
            let stop = Stop {
                converge_deg: Some(bad),
                max_iter: 8,
            };
            let e = calibrate_with(&mut f, 36.0, 0.0, 0.5, stop).unwrap_err();
            assert!(e.to_string().contains("convergence threshold"), "{e}");
            assert_eq!(calls, 0);
        }
    }

    #[test]
    fn calibration_refuses_a_target_outside_the_bracket() {
        let mut f = |g: f64| Ok(Reading::Angle(20.0 + 10.0 * g));
        let e = calibrate_with(&mut f, 40.0, 0.0, 0.5, Stop::seed(8)).unwrap_err();
        assert!(e.to_string().contains("not between"), "{e}");
        // A target below a bracket whose upper end is steeper than measurable.
        let mut f = |g: f64| {
            Ok(if g > 0.3 {
                Reading::Steeper("stands".into())
            } else {
                Reading::Angle(30.0 + 10.0 * g)
            })
        };
        let e = calibrate_with(&mut f, 20.0, 0.0, 0.5, Stop::seed(8)).unwrap_err();
        assert!(
            e.to_string().contains("not between") && e.to_string().contains("steeper"),
            "{e}"
        );
        // An angle that falls with γ (the standard class-A heap's, docs/validation.md).
        let mut f = |g: f64| Ok(Reading::Angle(43.0 - 40.0 * g));
        let e = calibrate_with(&mut f, 36.0, 0.0, 0.5, Stop::seed(8)).unwrap_err();
        assert!(e.to_string().contains("falls with γ"), "{e}");
        // A lower end that is already steeper than measurable.
        let mut f = |_: f64| Ok(Reading::Steeper("the column stood".into()));
        let e = calibrate_with(&mut f, 36.0, 0.0, 0.5, Stop::seed(8)).unwrap_err();
        assert!(
            e.to_string().contains("lower end") && e.to_string().contains("column stood"),
            "{e}"
        );
    }

    /// Above γ = 0.3 the synthetic heap is steeper than measurable (the column stands): the
    /// calibration bisects from the steep end until it has a secant bracket, recovers a γ
    /// within 5 %, and records the unmeasured heaps with their reason.
    #[test]
    fn calibration_bisects_from_an_end_steeper_than_measurable() {
        let curve = |g: f64| 30.0 + 60.0 * g;
        let target = curve(0.12);
        let mut calls = Vec::new();
        let mut f = |g: f64| {
            calls.push(g);
            Ok(if g > 0.3 {
                Reading::Steeper(format!("column stands at {g}"))
            } else {
                Reading::Angle(curve(g))
            })
        };
        let c = calibrate_with(&mut f, target, 0.0, 0.5, Stop::seed(8)).unwrap();
        assert!((c.angle_deg / target - 1.0).abs() <= TOLERANCE, "{c:?}");
        assert!(
            (c.surface_energy - 0.12).abs() <= TOLERANCE * target / 60.0 + 1e-12,
            "{c:?}"
        );
        // Ends first, then the midpoint 0.25 (no secant to the steep end).
        assert_eq!(&calls[..3], &[0.0, 0.5, 0.25]);
        assert_eq!(c.evaluated[1].angle_deg, None);
        assert_eq!(
            c.evaluated[1].steeper.as_deref(),
            Some("column stands at 0.5")
        );
        assert_eq!(c.evaluated.len(), calls.len());
    }

    #[test]
    fn band_of_a_linear_curve_is_the_inverse_image() {
        // angle = 20 + 20 γ: 5 % of 23° is ±1.15°, i.e. γ in 0.15 ± 0.0575.
        let b = band(&[(0.0, 20.0), (0.5, 30.0)], 23.0, 0.05);
        assert_eq!(b.len(), 1);
        assert!((b[0].0 - 0.0925).abs() < 1e-12 && (b[0].1 - 0.2075).abs() < 1e-12);
        // A flat curve: the whole bracket is in the band.
        let b = band(&[(0.0, 23.0), (0.25, 23.5), (0.5, 22.8)], 23.0, 0.05);
        assert_eq!(b, vec![(0.0, 0.5)]);
    }

    #[test]
    fn bad_case_is_rejected() {
        let mut c = HeapCase::standard("A", 0.15, 1);
        c.lift_speed = 0.0;
        assert!(run(&c, 1).unwrap_err().to_string().contains("lift_speed"));
        let mut c = HeapCase::standard("A", 0.15, 1);
        c.column_width = 0.2;
        assert!(run(&c, 1).unwrap_err().to_string().contains("wider"));
    }
}
