//! Hopper discharge from the seed's stock bin: a periodic slice of the trough (x), the
//! parametric bin from θ and μ (y–z), six-sphere pellets drawn from pellets.csv, fill (on a
//! lattice, or by random sequential addition) and settle, lift the baffle with a prescribed
//! profile, and monitor the mass through a 5 mm zone past the gate every 0.02 s. Reports the steady rate (scaled from the slice to
//! the 500 mm trough), the flow time, and clogging. Instead of filling, a case can start
//! from a bed settled in LIGGGHTS ([`super::liggghts::StartBed`], `--start-bed FILE`).
//!
//! A user's own trough ([`BinStl`], `--bin-stl FILE`) replaces the parametric fixed walls
//! (floor, apron, back wall); the baffle stays the parametric plate in the gate plane, lifted
//! by μ, and the monitoring zone stays 5 mm past the gate. The STL must follow the stock
//! bin's coordinates:
//!
//! - x along the trough: the periodic slice direction. The profile must be uniform along x
//!   (the slice stands for every part of the trough) and the mesh must be at least
//!   `slice + 4 l_max` long (a pad of two pellet lengths either side); a mesh that does not
//!   already cover `[−pad, slice + pad]` is shifted along x so that the slice sits in its
//!   middle, and triangles out of the pellets' reach along x are dropped.
//! - y across the bin, towards the gate: the gate plane (the baffle) is y = 0.25 m; the bin
//!   lies at y < 0.25 m (the back of its bounding box is the back of the fill), anything past
//!   the gate (an apron) at y > 0.25 m. The STL holds no wall in the gate plane: the engine
//!   adds the baffle there.
//! - z up, the floor at the gate at z = 0 (within 0.5 mm): the opening is μ above z = 0.
//!
//! The default unit is the millimetre (`scale` 1e-3 m per file unit). The lattice fill puts a
//! pellet only where a vertical ray from its cell's centre goes down onto a triangle of the
//! mesh (the cell is above the floor) and the pellet's lowest point is at least the gap above
//! the highest mesh point over the cell's footprint (so no pellet starts inside or below a
//! wall, and none under an overhang).

use crate::clump::{Clump, Rng, SEED_SPHERES, draw_rod, rod_spheres};
use crate::contact::{
    ClumpContacts, CohesiveFriction, ContactDamping, CoulombLimit, DampingTension, PairParams,
    RollingArm, RollingLoad, RollingModel,
};
use crate::material::MaterialDb;
use crate::mesh::{BinGeometry, Lift, Mesh, Triangle, parse_stl};
use crate::world::{Body, Config, World};
use crate::{DemError, V3};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};
use sha2::Digest;
use std::path::Path;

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
    #[serde(default, skip_serializing_if = "is_seed_rod")]
    pub rod: RodSpheres,
    /// Normal force of the Coulomb limit of cohesive contacts (omitted when the default).
    #[serde(default, skip_serializing_if = "is_default_friction")]
    pub cohesive_friction: CohesiveFriction,
    /// Normal force of the rolling torque of cohesive contacts (omitted when the default).
    #[serde(default, skip_serializing_if = "is_default_rolling_load")]
    pub rolling_load: RollingLoad,
    /// Pellet orientations of the lattice fill (omitted when the default).
    #[serde(default, skip_serializing_if = "is_default_fill")]
    pub fill: FillOrientation,
    /// Rolling friction model. Omitted from the serialization (and so from the cache key)
    /// when `Directional`, and read as `Directional` when absent: the model of every case
    /// cached before the representative case moved to `Cdt`, whose keys stay valid.
    #[serde(default = "directional", skip_serializing_if = "is_directional")]
    pub rolling: RollingModel,
    /// Lever arm of the directional rolling torque (only with `rolling` directional;
    /// omitted from the serialization when the default, the sphere's radius).
    #[serde(default, skip_serializing_if = "is_default_arm")]
    pub rolling_arm: RollingArm,
    /// How the sphere-pair contacts between two pellets add up (omitted from the
    /// serialization when the default, every sphere pair a full contact).
    #[serde(default, skip_serializing_if = "is_default_clump_contacts")]
    pub clump_contacts: ClumpContacts,
    /// Multiplier of the paper's rolling friction coefficients (pellet–pellet and
    /// pellet–steel); omitted from the serialization when 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub rolling_scale: f64,
    /// Multipliers of the paper's sliding (Coulomb) friction coefficients of materials.csv:
    /// `[pellet–pellet (0.41), pellet–steel (0.30)]`; omitted from the serialization when
    /// both are 1.
    #[serde(default = "ones", skip_serializing_if = "are_ones")]
    pub sliding_scale: [f64; 2],
    /// Multiplier of the pellet–steel sliding friction on the baffle plate alone (on top of
    /// `sliding_scale`'s steel factor); a diagnostic of what the gate's face carries.
    /// Omitted from the serialization when 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub baffle_sliding_scale: f64,
    /// A user's own bin walls (STL) replacing the parametric floor, apron and back wall
    /// (`trunc_width` is then unused: the mesh sets the back of the bin). Left out of the
    /// serialization when `None`, so cases without it keep their inputs hash.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bin_stl: Option<BinStl>,
    /// Close the slice with flat steel end walls at x = 0 and x = `slice` instead of the
    /// periodic boundary: the paper's bin is a 500 mm box, so a slice of 500 mm with end walls
    /// is the whole trough. (A shorter walled slice weighs the walls by 500/slice against the
    /// trough and scatters more: docs/dem.md, "End walls".) Left out of the serialization
    /// when false, so periodic cases keep their inputs hash.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub end_walls: bool,
    /// Length of a horizontal steel apron that continues the gate floor (z = 0) past the
    /// gate plane before the pellets fall off its edge, m. The paper describes no floor
    /// past the gate (its DEM model names an outlet port and a collection device below
    /// it), so the stock bin has none (0); an apron lets the spill pile up in front of the
    /// slot and is a diagnostic of how much the outlet's surroundings set the rate.
    /// Stock bin only (a user's STL carries its own). Omitted from the serialization when 0,
    /// so cases without it keep their inputs hash.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub apron: f64,
    /// Pellet sizes: drawn from pellets.csv (the default) or all of the class's mean size
    /// (LIGGGHTS's template: a diagnostic of what the size spread does). Omitted from the
    /// serialization when drawn, so other cases keep their inputs hash.
    #[serde(default, skip_serializing_if = "is_default_sizes")]
    pub sizes: PelletSizes,
    /// A settled bed to start from instead of the fill and its fall: a LIGGGHTS dump of the
    /// same case (`write_dump` by bench/liggghts/in.hopper at the baffle's opening), read by
    /// [`super::liggghts::StartBed`]. The engine then settles it again to its own criterion
    /// (its tangential springs start at zero) and opens the baffle. Stock periodic bin only;
    /// omitted from the serialization when `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_bed: Option<super::liggghts::StartBed>,
    /// What the Coulomb limit holds, on pellet and wall contacts alike (the whole
    /// tangential force by default; the spring alone as LIGGGHTS-PUBLIC 3.8 does). Omitted
    /// from the serialization when the default.
    #[serde(default, skip_serializing_if = "is_default_coulomb")]
    pub coulomb_limit: CoulombLimit,
    /// Length of the gate's opening along the trough, centred in the slice, m; 0 (the
    /// default, READING.md's reading) opens the whole slice. Beside a shorter gate the gate
    /// plane is a fixed steel wall from the floor to the bin's top (the baffle plate covers
    /// the opening alone), so the bed beside it must flow sideways to get out. With
    /// `end_walls` and a 500 mm slice, a gate of that length in the paper's trough; in a
    /// periodic slice, one such gate every slice length. Omitted from the serialization
    /// when 0, so cases without it keep their inputs hash.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub gate: f64,
    /// JKR surface energy γ of the pellet–steel pair (every wall: bin, baffle, cheeks, end
    /// walls), J/m², under the pellet pairs' convention (w = 2γ) and scaled with the
    /// stiffness as theirs. The paper gives none for that pair, so 0 (no wall cohesion) is
    /// the default; a reading to test, not a fact. Omitted from the serialization when 0, so
    /// cases without it keep their inputs hash.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub wall_surface_energy: f64,
    /// Which mass sets the contacts' damping (pellet and wall contacts alike): the body
    /// masses (the default, revision 2's model) or the effective mass along the normal
    /// shared among a body pair's contacts ([`ContactDamping::Effective`]). Omitted from
    /// the serialization when the default, so cases without it keep their inputs hash.
    #[serde(default, skip_serializing_if = "is_default_damping")]
    pub contact_damping: ContactDamping,
    /// Whether a contact without cohesion may pull at its end (the default, revision 2's
    /// model) or its normal force is clamped at 0 ([`DampingTension::Clamp`]). Omitted from
    /// the serialization when the default.
    #[serde(default, skip_serializing_if = "is_default_tension")]
    pub damping_tension: DampingTension,
}

fn is_default_tension(d: &DampingTension) -> bool {
    *d == DampingTension::default()
}

fn is_default_damping(d: &ContactDamping) -> bool {
    *d == ContactDamping::default()
}

/// Where the pellets' sizes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PelletSizes {
    /// Diameter and length of each pellet drawn from the class's normal distributions
    /// (pellets.csv, truncated at ±3 SD).
    #[default]
    Drawn,
    /// Every pellet of the class's mean diameter and length. The draws are still made, so a
    /// lattice fill puts the pellets where the drawn case does.
    Mean,
}

fn is_default_coulomb(c: &CoulombLimit) -> bool {
    *c == CoulombLimit::Total
}

fn is_default_sizes(s: &PelletSizes) -> bool {
    *s == PelletSizes::Drawn
}

/// How the lattice fill orients the pellets before they fall into the bin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FillOrientation {
    /// Layers alternate the pellet axis between x (along the trough, parallel to the gate)
    /// and y (towards the gate), ±3° of yaw noise: dense, so the column is short.
    #[default]
    Layered,
    /// Every pellet gets a uniformly random yaw in square cells of one pellet length (no
    /// preferred direction in the horizontal plane; the column is about 4x taller).
    RandomYaw,
    /// No lattice: each pellet gets a uniformly random orientation in 3-D and a random
    /// position in the bin, kept only where it overlaps no wall and no pellet placed before
    /// (random sequential addition, bottom up: the region's top rises by half a diameter
    /// whenever [`RANDOM_FILL_TRIES`] draws in a row fail). This is how a package's static
    /// box factory fills: a loose random packing with no preferred axis. Stock bin only.
    Random,
}

/// Consecutive rejected draws of [`FillOrientation::Random`] before its region's top rises.
pub const RANDOM_FILL_TRIES: usize = 200;

fn directional() -> RollingModel {
    RollingModel::Directional
}

fn is_directional(r: &RollingModel) -> bool {
    *r == RollingModel::Directional
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn ones() -> [f64; 2] {
    [1.0, 1.0]
}

fn are_ones(x: &[f64; 2]) -> bool {
    *x == [1.0, 1.0]
}

fn is_default_fill(f: &FillOrientation) -> bool {
    *f == FillOrientation::default()
}

fn null_as_infinity<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

/// How many spheres make a pellet rod.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RodSpheres {
    /// This many for every class.
    Fixed(usize),
    /// Per class, the fewest (at least six) whose grooves are no deeper than this fraction
    /// of the sphere radius at the class's mean size ([`crate::clump::rod_spheres`]).
    MaxGroove(f64),
}

impl Default for RodSpheres {
    fn default() -> Self {
        RodSpheres::Fixed(SEED_SPHERES)
    }
}

impl RodSpheres {
    /// Spheres per rod of `class`.
    pub fn for_class(&self, class: &crate::material::PelletClass) -> usize {
        match *self {
            RodSpheres::Fixed(n) => n.max(2),
            RodSpheres::MaxGroove(g) => rod_spheres(class.diameter_mean, class.length_mean, g),
        }
    }
}

fn is_seed_rod(r: &RodSpheres) -> bool {
    *r == RodSpheres::default()
}

fn is_default_friction(f: &CohesiveFriction) -> bool {
    *f == CohesiveFriction::default()
}

fn is_default_arm(a: &RollingArm) -> bool {
    *a == RollingArm::default()
}

fn is_default_clump_contacts(m: &ClumpContacts) -> bool {
    *m == ClumpContacts::default()
}

fn is_default_rolling_load(f: &RollingLoad) -> bool {
    *f == RollingLoad::default()
}

/// Default STL unit: millimetres (metres per file unit).
pub const STL_SCALE_MM: f64 = 1e-3;
/// The mesh's bounding box must reach the gate plane (and cover the slice's pad along x)
/// within this, m (far above the STL's round-off, far below a pellet).
const GATE_PLANE_TOL: f64 = 1e-6;
/// The floor under the gate must lie within this of z = 0, m (2 % of the smallest baffle
/// opening of the table, 26 mm).
const GATE_FLOOR_TOL: f64 = 0.5e-3;
/// The fill's footprint test ignores walls within this of a lattice cell's edge, m (a wall on
/// the edge of a cell is at least gap/2, 0.25–0.5 mm, from its pellet; this is above the
/// STL's round-off of about 1e-10 m and far below the gap).
const FOOTPRINT_TOL: f64 = 1e-6;

/// A user's own bin walls: an STL file, its unit and the SHA-256 of its bytes (so that the
/// case, and the rate table's inputs hash, change when the file does).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BinStl {
    /// Path of the STL file (ASCII or binary), as given.
    pub path: String,
    /// Metres per file unit (1e-3: the file is in millimetres).
    pub scale: f64,
    /// SHA-256 of the file's bytes, lower-case hex.
    pub sha256: String,
}

pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    crate::hex(&sha2::Sha256::digest(bytes))
}

/// The bytes of a file a case names by path (a user's STL bin, a settled bed).
pub(crate) fn read_case_file(path: &str) -> Result<Vec<u8>, DemError> {
    std::fs::read(path).map_err(|source| DemError::Io {
        path: path.to_string(),
        source,
    })
}

/// The problem, if `bytes` are no longer the file whose SHA-256 the case recorded.
pub(crate) fn changed_since(bytes: &[u8], sha256: &str) -> Option<String> {
    let now = sha256_hex(bytes);
    (now != sha256).then(|| {
        format!("the file changed since the case was made (SHA-256 {sha256} then, {now} now)")
    })
}

impl BinStl {
    /// Reads the file and records its hash (the file is parsed and checked when the case is
    /// built).
    pub fn from_file(path: &Path, scale: f64) -> Result<Self, DemError> {
        let p = path.display().to_string();
        if !(scale.is_finite() && scale > 0.0) {
            return Err(DemError::Stl {
                path: p,
                problem: format!("scale {scale} must be a positive number of metres per unit"),
            });
        }
        let bytes = read_case_file(&p)?;
        Ok(BinStl {
            path: p,
            scale,
            sha256: sha256_hex(&bytes),
        })
    }

    fn error(&self, problem: String) -> DemError {
        DemError::Stl {
            path: self.path.clone(),
            problem,
        }
    }

    /// Reads and parses the file (scaled to metres), checking that it is still the file that
    /// was hashed and that every coordinate is finite.
    pub fn triangles(&self) -> Result<Vec<Triangle>, DemError> {
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(self.error(format!(
                "scale {} must be a positive number of metres per unit",
                self.scale
            )));
        }
        let bytes = read_case_file(&self.path)?;
        if bytes.is_empty() {
            return Err(self.error("the file is empty".into()));
        }
        if let Some(problem) = changed_since(&bytes, &self.sha256) {
            return Err(self.error(problem));
        }
        let tris = parse_stl(&bytes, self.scale).map_err(|p| self.error(p))?;
        let finite = |v: &V3| v.iter().all(|c| c.is_finite());
        if let Some(k) = tris
            .iter()
            .position(|t| !(finite(&t.a) && finite(&t.b) && finite(&t.c) && finite(&t.n)))
        {
            return Err(self.error(format!(
                "facet {} (of the non-degenerate ones) has a non-finite coordinate",
                k + 1
            )));
        }
        Ok(tris)
    }
}

/// Bounding box of triangles (`None` for none).
fn bbox(tris: &[Triangle]) -> Option<(V3, V3)> {
    let mut it = tris.iter().flat_map(|t| [t.a, t.b, t.c]);
    let first = it.next()?;
    Some(it.fold((first, first), |(lo, hi), v| (lo.inf(&v), hi.sup(&v))))
}

/// Highest point of triangle `t` over the rectangle `[x0, x1] × [y0, y1]` of the x–y plane
/// (the triangle clipped to the rectangle's prism, Sutherland–Hodgman), `None` when it does
/// not reach over the rectangle.
fn max_z_over(t: &Triangle, x0: f64, x1: f64, y0: f64, y1: f64) -> Option<f64> {
    let (lo, hi) = (t.a.inf(&t.b).inf(&t.c), t.a.sup(&t.b).sup(&t.c));
    if hi.x < x0 || lo.x > x1 || hi.y < y0 || lo.y > y1 {
        return None;
    }
    let mut poly = vec![t.a, t.b, t.c];
    // (axis, bound, sign): keep points with sign · (p[axis] − bound) ≥ 0.
    for (axis, bound, sign) in [(0, x0, 1.0), (0, x1, -1.0), (1, y0, 1.0), (1, y1, -1.0)] {
        let mut out = Vec::with_capacity(poly.len() + 1);
        for (i, p) in poly.iter().enumerate() {
            let q = poly[(i + 1) % poly.len()];
            let dp = sign * (p[axis] - bound);
            let dq = sign * (q[axis] - bound);
            if dp >= 0.0 {
                out.push(*p);
            }
            if (dp >= 0.0) != (dq >= 0.0) {
                out.push(p + (q - p) * (dp / (dp - dq)));
            }
        }
        if out.is_empty() {
            return None;
        }
        poly = out;
    }
    poly.iter().map(|p| p.z).reduce(f64::max)
}

/// Heights where the vertical line through (x, y) crosses the non-vertical triangles.
fn vertical_hits(tris: &[Triangle], x: f64, y: f64) -> impl Iterator<Item = f64> + '_ {
    tris.iter().filter_map(move |t| {
        if t.n.z.abs() < 1e-9 {
            return None;
        }
        // Barycentric coordinates of (x, y) in the triangle's x–y projection.
        let (e1, e2) = (t.b - t.a, t.c - t.a);
        let det = e1.x * e2.y - e2.x * e1.y;
        let (px, py) = (x - t.a.x, y - t.a.y);
        let u = (px * e2.y - e2.x * py) / det;
        let v = (e1.x * py - px * e1.y) / det;
        let eps = 1e-12;
        (u >= -eps && v >= -eps && u + v <= 1.0 + eps).then(|| t.a.z + u * e1.z + v * e2.z)
    })
}

/// Reads a user's bin, places it along x for the slice `[0, slice]` with `pad` either side,
/// drops the triangles out of reach, and checks it against the coordinate convention of the
/// module header.
fn user_walls(stl: &BinStl, gate_y: f64, slice: f64, pad: f64) -> Result<Mesh, DemError> {
    let mm = |v: f64| v * 1e3;
    let mut tris = stl.triangles()?;
    let (lo, hi) = bbox(&tris).ok_or_else(|| stl.error("no triangles".into()))?;
    let (x0, x1) = (-pad, slice + pad);
    // (Within GATE_PLANE_TOL: a mesh written from the stock walls covers the pad up to its
    // round-off.)
    if lo.x > x0 + GATE_PLANE_TOL || hi.x < x1 - GATE_PLANE_TOL {
        if hi.x - lo.x < x1 - x0 - 2.0 * GATE_PLANE_TOL {
            return Err(stl.error(format!(
                "spans {:.1} mm along x (the trough); the {:.1} mm periodic slice needs {:.1} mm (two pellet lengths either side)",
                mm(hi.x - lo.x),
                mm(slice),
                mm(x1 - x0)
            )));
        }
        let dx = V3::new(slice / 2.0 - (lo.x + hi.x) / 2.0, 0.0, 0.0);
        for t in &mut tris {
            t.a += dx;
            t.b += dx;
            t.c += dx;
        }
    }
    tris.retain(|t| t.a.x.max(t.b.x).max(t.c.x) >= x0 && t.a.x.min(t.b.x).min(t.c.x) <= x1);
    if tris.len() > 0xFFFFF {
        return Err(stl.error(format!(
            "{} triangles within the slice's reach; at most {} per wall",
            tris.len(),
            0xFFFFF
        )));
    }
    let (lo, hi) = bbox(&tris).ok_or_else(|| stl.error("no triangles near the slice".into()))?;
    if hi.y < gate_y - GATE_PLANE_TOL || lo.y >= gate_y {
        return Err(stl.error(format!(
            "bounding box y ∈ [{:.3}, {:.3}] mm does not reach the gate plane y = {:.1} mm from the bin side (x along the trough, y across towards the gate, z up; docs/dem.md)",
            mm(lo.y),
            mm(hi.y),
            mm(gate_y)
        )));
    }
    let under_fill = tris.iter().any(|t| {
        t.n.z.abs() >= 1e-9 && max_z_over(t, 0.0, slice, lo.y, gate_y - FOOTPRINT_TOL).is_some()
    });
    if !under_fill {
        return Err(stl.error(format!(
            "no triangle under the fill region x ∈ [0, {:.1}] mm, y ∈ [{:.1}, {:.1}] mm (x along the trough, y across towards the gate, z up; docs/dem.md)",
            mm(slice),
            mm(lo.y),
            mm(gate_y)
        )));
    }
    let y_gate_floor = gate_y - 1e-4;
    let floor =
        vertical_hits(&tris, slice / 2.0, y_gate_floor).min_by(|a, b| a.abs().total_cmp(&b.abs()));
    match floor {
        Some(z) if z.abs() <= GATE_FLOOR_TOL => {}
        Some(z) => {
            return Err(stl.error(format!(
                "the floor at the gate (y = {:.1} mm) is at z = {:.2} mm; the gate floor must be at z = 0 (the baffle opens μ above it)",
                mm(y_gate_floor),
                mm(z)
            )));
        }
        None => {
            return Err(stl.error(format!(
                "no floor under the gate at x = {:.1} mm, y = {:.1} mm",
                mm(slice / 2.0),
                mm(y_gate_floor)
            )));
        }
    }
    let name = Path::new(&stl.path)
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "bin".into());
    Ok(Mesh::new(&name, tris))
}

/// For every cell of a fill layer (row-major `iy · nx + ix`): the highest mesh point over the
/// cell's footprint, or `None` when no floor lies under the cell's centre.
fn column_tops(
    tris: &[Triangle],
    nx: usize,
    ny: usize,
    sx: f64,
    yb: f64,
    cy: f64,
) -> Vec<Option<f64>> {
    let mut out = Vec::with_capacity(nx * ny);
    for iy in 0..ny {
        for ix in 0..nx {
            let y = yb + (iy as f64 + 0.5) * cy;
            let x = (ix as f64 + 0.5) * sx;
            if vertical_hits(tris, x, y).next().is_none() {
                out.push(None);
                continue;
            }
            let (x0, x1) = (x - sx / 2.0 + FOOTPRINT_TOL, x + sx / 2.0 - FOOTPRINT_TOL);
            let (y0, y1) = (y - cy / 2.0 + FOOTPRINT_TOL, y + cy / 2.0 - FOOTPRINT_TOL);
            out.push(
                tris.iter()
                    .filter_map(|t| max_z_over(t, x0, x1, y0, y1))
                    .reduce(f64::max),
            );
        }
    }
    out
}

impl HopperCase {
    /// A small discharge for tests, seconds in a debug build: 12 class-C pellets (72 spheres)
    /// in a 50 mm bin and a 40 mm slice, two lattice layers over the sloping floor, soft
    /// (shear moduli × 0.001, so the time step is long; the overlap under the tiny bed's
    /// weight stays near 5 % of d), stopped after 0.12 s of flow through a 34 mm opening,
    /// mid-discharge. Not a physical case (the stiffness ladder rules out the softening).
    pub fn dozen_pellets(seed: u64) -> Self {
        HopperCase {
            fill_kg: 0.0072,
            trunc_width: 0.05,
            stiffness_scale: 0.001,
            // Softened this far, an unscaled surface energy makes the few pellets a sticky
            // lump whose settling time is chaotic; the collisional scaling keeps them a
            // granular flow.
            cohesion_exponent: 0.4,
            lift_time: 0.02,
            max_flow_time: 0.12,
            slice: 0.04,
            ..HopperCase::representative("C", 63.0, 34.0, seed)
        }
    }

    /// The representative case of the rate table (docs/dem.md explains each choice): the
    /// paper's stiffness (no softened particle reproduced its rate, see the stiffness
    /// ladders in docs/dem.md) and the seed's six-sphere rods (the issue's model; in this case
    /// they arch class A at every opening, where 11-sphere rods flow before they arch:
    /// docs/dem.md, "Class A with smooth rods"). Softening by
    /// `stiffness_scale` keeps the pull-off force (`cohesion_exponent` 0), the closer of the
    /// two scalings tried. Rolling friction in the relative (`cdt`) form: it resists the
    /// relative rotation of the two bodies, so a rigidly turning pair feels none (the
    /// directional form on each body's own ω does not have that frame independence), and it
    /// came closer to the paper's Table 3 at the paper's stiffness (docs/dem.md, "Rolling
    /// friction form"). A 120 mm periodic slice (7–9 pellet lengths) with 540 g: in the
    /// 40 mm slice of the earlier tables (2.4–2.9 lengths of B and C) 11 of the 30 B and C
    /// seeds of the table arched at rest, in the 120 mm slice 2 of 30 (docs/dem.md, "Slice
    /// width"): an arch that only has to hold over 40 mm of periodic trough is mostly a
    /// finite-size artefact.
    pub fn representative(class: &str, slope_deg: f64, baffle_mm: f64, seed: u64) -> Self {
        HopperCase {
            class: class.to_string(),
            slope_deg,
            baffle_mm,
            slice: 0.12,
            trunc_width: 0.10,
            fill_kg: 0.54,
            stiffness_scale: 1.0,
            cohesion_exponent: 0.0,
            dt_fraction: 0.2,
            lift_time: 0.05,
            max_flow_time: 1.5,
            surface_energy: None,
            seed,
            rod: RodSpheres::default(),
            cohesive_friction: CohesiveFriction::default(),
            rolling_load: RollingLoad::default(),
            fill: FillOrientation::default(),
            rolling: RollingModel::Cdt,
            rolling_arm: RollingArm::Sphere,
            clump_contacts: ClumpContacts::Spheres,
            rolling_scale: 1.0,
            sliding_scale: [1.0, 1.0],
            baffle_sliding_scale: 1.0,
            bin_stl: None,
            end_walls: false,
            apron: 0.0,
            sizes: PelletSizes::Drawn,
            start_bed: None,
            coulomb_limit: CoulombLimit::Total,
            gate: 0.0,
            wall_surface_energy: 0.0,
            contact_damping: ContactDamping::Body,
            damping_tension: DampingTension::Pull,
        }
    }

    /// The case as it enters cache keys and inputs hashes: a rod rule that gives this class
    /// the seed's six spheres is the seed's rod (the run is the same, only the sphere count
    /// reaches the simulation), so `--max-groove 0.1` tables share their B and C cases with
    /// six-sphere tables. Every other field is kept as it is.
    pub fn keyed(&self) -> HopperCase {
        let mut c = self.clone();
        if let RodSpheres::MaxGroove(_) = c.rod
            && let Ok(class) = MaterialDb::paper().class(&c.class)
            && c.rod.for_class(class) == SEED_SPHERES
        {
            c.rod = RodSpheres::Fixed(SEED_SPHERES);
        }
        c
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
    /// Time to discharge the seed's 12 kg at the steady rate, s (infinite when clogged; JSON
    /// has no infinity, so it is written as null and read back as infinity).
    #[serde(deserialize_with = "null_as_infinity")]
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
    /// What is left above the gate at the end of the run: per 10 mm band of distance from
    /// the gate plane, (band centre, height of the highest pellet centre above the gate
    /// floor), both in mm; empty bands are left out. A standing arch keeps the bed top well
    /// above the slot at the gate; a bed drained to its angle of repose has its top rising
    /// from the slot's edge into the bin. (Absent from cache entries written before it:
    /// read back empty.)
    #[serde(default)]
    pub bed_top_mm: Vec<(f64, f64)>,
    /// Where along the trough the mass through the zone came from: per 10 mm band of x
    /// across the slice (the last band takes the remainder), (band centre, grams through),
    /// from each pellet's centre when it passed. Even across a periodic slice; with end
    /// walls it shows how far the walls' slowing reaches. (Absent from cache entries
    /// written before it: read back empty.)
    #[serde(default)]
    pub passed_by_x_g: Vec<(f64, f64)>,
}

/// Band width of [`Discharge::bed_top_mm`] and [`Discharge::passed_by_x_g`], m.
const BED_TOP_BAND: f64 = 0.01;

/// The free surface of the pellets not yet through the zone (see
/// [`Discharge::bed_top_mm`]); `gate_y` is the gate plane.
fn bed_top(w: &World, passed: &[bool], gate_y: f64) -> Vec<(f64, f64)> {
    let mut top: std::collections::BTreeMap<i64, f64> = Default::default();
    for b in not_passed(w, passed).filter(|b| b.pos.y <= gate_y) {
        let band = ((gate_y - b.pos.y) / BED_TOP_BAND).floor() as i64;
        let z = top.entry(band).or_insert(f64::NEG_INFINITY);
        *z = z.max(b.pos.z);
    }
    top.into_iter()
        .map(|(k, z)| ((k as f64 + 0.5) * BED_TOP_BAND * 1e3, z * 1e3))
        .collect()
}

/// The parametric fixed walls (floor, apron, back wall) that [`build`] uses for `case`
/// without a user's bin, in metres: a template in the coordinates a user's STL must follow.
pub fn stock_walls(case: &HopperCase, db: &MaterialDb) -> Result<Mesh, DemError> {
    let class = db.class(&case.class)?;
    let (geo, pad) = stock_geometry(case, class);
    Ok(geo.meshes(-pad, case.slice + pad).0)
}

/// The seed's bin for `case` and the wall pad along x either side of the slice (two of the
/// longest pellets).
pub(crate) fn stock_geometry(
    case: &HopperCase,
    class: &crate::material::PelletClass,
) -> (BinGeometry, f64) {
    let mut geo = BinGeometry::seed(case.slope_deg);
    geo.trunc_width = case.trunc_width.min(geo.width);
    geo.apron = case.apron;
    let l_max = class.length_mean + 3.0 * class.length_sd;
    (geo, 2.0 * l_max)
}

/// Pellets of the case's fill: its mass over the mean pellet's (the measured `d × len`
/// cylinder at the particle density), at least one.
pub fn pellet_count(case: &HopperCase, class: &crate::material::PelletClass) -> usize {
    let m_mean = class.solid.density * std::f64::consts::PI / 4.0
        * class.diameter_mean.powi(2)
        * class.length_mean;
    (case.fill_kg / m_mean).round().max(1.0) as usize
}

/// The case's pellet–pellet and pellet–steel pair constants: the class's γ (or the case's)
/// and the case's pellet–steel γ, the stiffness and cohesion scalings, and the case's
/// friction and rolling scales.
pub fn case_pairs(
    case: &HopperCase,
    db: &MaterialDb,
    class: &crate::material::PelletClass,
) -> (PairParams, PairParams) {
    let gamma = case.surface_energy.unwrap_or(class.surface_energy);
    let (mut pp, mut pw) = super::pellet_pairs_scaled(
        db,
        class,
        case.stiffness_scale,
        gamma,
        case.cohesion_exponent,
    );
    pp.cohesive_friction = case.cohesive_friction;
    pp.rolling_load = case.rolling_load;
    pp.coulomb_limit = case.coulomb_limit;
    pw.coulomb_limit = case.coulomb_limit;
    pp.damping_tension = case.damping_tension;
    pw.damping_tension = case.damping_tension;
    // Wall cohesion, when a case sets it, follows the pellet pairs' rules.
    pw.work_adhesion =
        2.0 * case.wall_surface_energy * case.stiffness_scale.powf(case.cohesion_exponent);
    pw.cohesive_friction = case.cohesive_friction;
    pw.rolling_load = case.rolling_load;
    pp.rolling_friction *= case.rolling_scale;
    pw.rolling_friction *= case.rolling_scale;
    pp.friction *= case.sliding_scale[0];
    pw.friction *= case.sliding_scale[1];
    (pp, pw)
}

/// The case's time step: `dt_fraction` of the Rayleigh step of the class's smallest sphere.
pub fn case_dt(case: &HopperCase, class: &crate::material::PelletClass) -> f64 {
    super::time_step(
        &class.solid,
        super::smallest_radius(class),
        case.stiffness_scale,
        case.dt_fraction,
    )
}

/// The monitoring zone starts this far past the gate plane, m (the seed's 5 mm zone).
pub const ZONE_PAST_GATE: f64 = 0.005;
/// A body that falls below this height (the gate floor is at 0) is removed, m.
pub const KILL_Z: f64 = -0.05;
/// The simulated box reaches this far behind the bin's back, past its front (the gate or
/// the apron's end) and above its top, m.
pub const BOX_BEHIND: f64 = 0.01;
/// See [`BOX_BEHIND`].
pub const BOX_PAST_FRONT: f64 = 0.04;
/// See [`BOX_BEHIND`].
pub const BOX_ABOVE_TOP: f64 = 0.4;

/// Settling before the baffle opens: until every pellet is slower than this, m/s ...
pub const SETTLE_SPEED: f64 = 0.05;
/// ... or this much time has passed, s.
pub const SETTLE_MAX_S: f64 = 1.0;

/// The fill may place pellets up to this far above the bin's top (the stock bin's long wall,
/// or a user's mesh's highest point), m: the lattice fill refuses a fill that does not fit
/// below it, and the random fill's region ends there.
pub const FILL_ABOVE_TOP: f64 = 0.38;

/// The lattice fill gives up after this many layers, whatever the bin (a layer is at least
/// one pellet diameter, so 100,000 layers are over 300 m of fill: never reached in the stock
/// bin, whose slopes [`slope_range_deg`] keeps below 5 m, but a bound on the loop for a
/// user's mesh of any height).
pub const MAX_FILL_LAYERS: usize = 100_000;

/// The bin slopes θ (from the vertical, degrees) that the stock bin's generator
/// ([`BinGeometry::seed`]) supports: the open interval `(min, 90)`, min ≈ 3.31°.
///
/// - Below 90°: the floor falls `width · cot θ` from the back of the bin to the gate, its
///   low end, where the generator puts the gate floor (z = 0) and the baffle. At 90° the
///   floor is level, and beyond 90° it rises towards the gate (a negative fall: the gate is
///   no longer at the floor's low end and the long wall is lower than the short one).
/// - Above min: at 0° the fall is infinite (a vertical floor holds no bin, and the lattice
///   fill's loop would never end), and as θ goes to 0 the bin grows without bound (14 m at
///   1°). The bin must still settle its fill before the baffle opens: the settle stops after
///   [`SETTLE_MAX_S`] whatever the speeds, so a pellet placed at the top of the fill region
///   ([`FILL_ABOVE_TOP`] above the long wall `L = width · cot θ + short wall`) must reach the
///   gate floor in that time falling from rest (the fill gives it 0.5 m/s downwards, so this
///   is on the safe side): `L + FILL_ABOVE_TOP ≤ g · SETTLE_MAX_S² / 2`, i.e.
///   `θ ≥ atan(width / (g · SETTLE_MAX_S² / 2 − FILL_ABOVE_TOP − short wall))`. That also
///   bounds the fill's loops: the fill region is at most 4.9 m high.
pub fn slope_range_deg() -> (f64, f64) {
    let geo = BinGeometry::seed(63.0);
    let g = Config::new(1.0, V3::zeros(), V3::zeros()).gravity.norm();
    let fall = 0.5 * g * SETTLE_MAX_S * SETTLE_MAX_S;
    let min = (geo.width / (fall - FILL_ABOVE_TOP - geo.short_wall))
        .atan()
        .to_degrees();
    (min, 90.0)
}

/// Refuses a bin slope outside [`slope_range_deg`] (or not a number), naming the flag.
pub fn check_slope(slope_deg: f64) -> Result<(), DemError> {
    let (lo, hi) = slope_range_deg();
    // (Written so that NaN fails.)
    if slope_deg > lo && slope_deg < hi {
        return Ok(());
    }
    Err(DemError::Config(format!(
        "the bin slope (--slope-deg, θ from the vertical) must lie between {lo:.2}° and \
         {hi}°, both excluded, got {slope_deg}: at {hi}° and beyond the floor no longer falls \
         towards the gate, and below {lo:.2}° the bin (250 mm · cot θ + 200 mm high) is too \
         tall for its fill to settle in the {SETTLE_MAX_S} s before the baffle opens"
    )))
}

/// The baffle openings μ (mm) the case's bin can have: the half-open interval `(0, top]`,
/// `top` the height of the gate plane the baffle plate covers, which is the bin's long wall
/// `L = 250 mm · cot θ + 200 mm` (READING.md: the baffle is a gate in the long wall at the
/// floor's low end, lifting to open a slot of height μ; [`BinGeometry::long_wall`], 327.4 mm at
/// 63°), or for a user's STL bin the higher of L and the mesh's top, as [`build`] makes the
/// plate (`plates(.., hi.z.max(geo.long_wall()))`).
///
/// - Above 0: at μ ≤ 0 the gate never opens (the plate lifts by μ from z = 0), and a
///   non-finite μ lifts it by nothing a rate could be read at.
/// - At most `top`: the plate spans z = 0 to `top`; lifted by `top` its lower edge reaches the
///   wall's top and the whole gate plane is open. A larger μ opens nothing more (a slot
///   cannot be higher than the wall it is cut in): it only lifts the plate faster over the same
///   `lift_time`, so a table entry "at 500 mm" would be the wide-open gate's rate under a
///   wrong name.
/// - No lower bound from the pellets: an opening lower than a pellet is a gate the bed cannot
///   pass; it clogs, and a clogged entry is a legitimate table entry (the clog rule marks it;
///   the unit test `a_gate_lower_than_the_pellet_arches_and_the_run_ends_at_rest`).
///
/// The slope is checked first ([`check_slope`]: L is finite and positive only inside its
/// range); a user's STL is read and kept to the slice's reach as the build keeps it
/// ([`user_walls`]: its top is that of the triangles the build keeps, not the whole file's),
/// so a mesh the build refuses is refused here with the build's error.
pub fn baffle_range_mm(case: &HopperCase) -> Result<(f64, f64), DemError> {
    check_slope(case.slope_deg)?;
    let mut top = BinGeometry::seed(case.slope_deg).long_wall();
    if let Some(stl) = &case.bin_stl {
        let db = MaterialDb::paper();
        let (geo, pad) = stock_geometry(case, db.class(&case.class)?);
        let bin = user_walls(stl, geo.width, case.slice, pad)?;
        if let Some((_, hi)) = bbox(&bin.tris) {
            top = top.max(hi.z);
        }
    }
    Ok((0.0, top * 1e3))
}

/// The case's own consistency (what `build` and the LIGGGHTS export both need): a bin
/// slope the generator supports ([`check_slope`]), the body arm only with the directional
/// torque, a finite non-negative apron and only on the stock bin, a gate no longer than the
/// slice, a settled bed only in the stock periodic bin, a positive finite opening, slice, bin
/// width and fill, and a positive finite flow window.
pub fn check(case: &HopperCase) -> Result<(), DemError> {
    check_slope(case.slope_deg)?;
    if case.rolling_arm != RollingArm::Sphere && case.rolling != RollingModel::Directional {
        return Err(DemError::Config(format!(
            "the body arm of the rolling torque (--rolling-arm body) needs --rolling directional, \
             not {:?} (the cdt torque's arm is R*)",
            case.rolling
        )));
    }
    if !(case.apron >= 0.0 && case.apron.is_finite()) {
        return Err(DemError::Config(format!(
            "the apron past the gate must be at least 0 m long, got {}",
            case.apron
        )));
    }
    if case.apron > 0.0 && case.bin_stl.is_some() {
        return Err(DemError::Config(
            "an apron (--apron-mm) needs the stock bin: a user's STL bin carries its own floor \
             past the gate"
                .into(),
        ));
    }
    if !(case.gate >= 0.0 && case.gate <= case.slice) {
        return Err(DemError::Config(format!(
            "the gate's opening (--gate-mm) must be between 0 (the whole slice) and the slice's \
             {} mm along the trough, got {} mm",
            case.slice * 1e3,
            case.gate * 1e3
        )));
    }
    if !(case.wall_surface_energy >= 0.0 && case.wall_surface_energy.is_finite()) {
        return Err(DemError::Config(format!(
            "the pellet-steel surface energy (--wall-surface-energy) must be at least 0 J/m2, \
             got {}",
            case.wall_surface_energy
        )));
    }
    if case.start_bed.is_some() && (case.bin_stl.is_some() || case.end_walls) {
        return Err(DemError::Config(
            "a settled bed (--start-bed) needs the stock periodic bin, where LIGGGHTS's deck \
             settles it: not a user's STL bin (--bin-stl) or end walls (--end-walls)"
                .into(),
        ));
    }
    // γ × stiffness_scale^exponent: an infinite exponent makes the softened pellets'
    // cohesion 0 or infinite, NaN a NaN surface energy (`repose` and `drum` refuse it too,
    // `PelletModel::check`).
    if !case.cohesion_exponent.is_finite() {
        return Err(DemError::Config(format!(
            "the cohesion exponent (--cohesion-exponent) must be a finite number, got {}",
            case.cohesion_exponent
        )));
    }
    let positive = |x: f64| x > 0.0 && x.is_finite();
    if !(positive(case.baffle_mm)
        && positive(case.slice)
        && positive(case.trunc_width)
        && positive(case.fill_kg))
    {
        return Err(DemError::Config(format!(
            "hopper case needs positive baffle, slice, width, fill: {case:?}"
        )));
    }
    // The flow loop ends at the window's end (or when the bed has drained or clogged).
    if !positive(case.max_flow_time) {
        return Err(DemError::Config(format!(
            "the flow window (--max-flow-s) must be a positive number of seconds, got {}",
            case.max_flow_time
        )));
    }
    Ok(())
}

/// Builds the filled (unsettled) world; returns (world, baffle mesh index, geometry).
pub fn build(case: &HopperCase, db: &MaterialDb) -> Result<(World, usize, BinGeometry), DemError> {
    build_filled(case, db, Fill::Place)
}

/// What [`build_filled`] does with a lattice fill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fill {
    /// Draws and places every pellet: the run's build ([`build`]).
    Place,
    /// Counts the lattice cells that take a pellet, layer by layer as `Place` does, without
    /// drawing or placing one ([`preflight`]): the draws are most of a build's cost (each
    /// rod's inertia is integrated) and cannot change whether the fill fits
    /// ([`build_depends_on_seed`]), so the build fails, or not, as with `Place`, with the
    /// same error. The random fill and a settled bed are placed as with `Place`.
    Count,
}

/// [`build`], with the lattice fill placed or only counted (`fill`).
fn build_filled(
    case: &HopperCase,
    db: &MaterialDb,
    fill: Fill,
) -> Result<(World, usize, BinGeometry), DemError> {
    let class = db.class(&case.class)?;
    check(case)?;
    let pellets = pellet_count(case, class);
    let (pp, pw) = case_pairs(case, db, class);
    let dt = case_dt(case, class);
    let (geo, pad) = stock_geometry(case, class);
    let (l_max, d_max) = super::largest_pellet(class);
    let gap = super::LATTICE_GAP * d_max;
    let (x0, x1) = (-pad, case.slice + pad);
    // The baffle's plate covers the gate's openings; beside a shorter gate the gate plane
    // is fixed wall (`gate_cheeks`).
    let openings = gate_openings(case, x0, x1);
    // Fixed walls, baffle, and the bin's extent: back of the fill, front of the walls, top.
    let (bin, mut baffle, user, (y_back, y_front, top, z_low)) = match &case.bin_stl {
        None => {
            let (bin, _) = geo.meshes(x0, x1);
            let baffle = plates(&geo, "baffle", &openings, geo.long_wall());
            let extent = (geo.back_y(), geo.width + geo.apron, geo.long_wall(), -0.06);
            (bin, baffle, false, extent)
        }
        Some(stl) => {
            let bin = user_walls(stl, geo.width, case.slice, pad)?;
            let (lo, hi) = bbox(&bin.tris).ok_or_else(|| stl.error("no triangles".into()))?;
            let baffle = plates(&geo, "baffle", &openings, hi.z.max(geo.long_wall()));
            let extent = (
                lo.y,
                hi.y.max(geo.width + geo.apron),
                hi.z,
                (lo.z - 0.01).min(-0.06),
            );
            (bin, baffle, true, extent)
        }
    };
    let mut cfg = Config::new(
        dt,
        V3::new(0.0, y_back - BOX_BEHIND, z_low),
        V3::new(case.slice, y_front + BOX_PAST_FRONT, top + BOX_ABOVE_TOP),
    );
    cfg.periodic_x = (!case.end_walls).then_some(case.slice);
    cfg.kill_z = KILL_Z;
    cfg.rolling = case.rolling;
    cfg.rolling_arm = case.rolling_arm;
    cfg.clump_contacts = case.clump_contacts;
    cfg.contact_damping = case.contact_damping;
    let mut w = World::new(cfg, 1, pp)?;
    // Lattice fill: layers alternate the pellet axis between x (along the trough) and y.
    let (yb, yg) = (y_back, geo.width);
    let cell_long = l_max + gap;
    let cell_short = d_max + gap;
    let random = case.fill == FillOrientation::RandomYaw;
    let layer_cells = |along_x: bool| {
        let (cx, cy) = if random {
            (cell_long, cell_long)
        } else if along_x {
            (cell_long, cell_short)
        } else {
            (cell_short, cell_long)
        };
        let nx = (case.slice / cx).floor().max(1.0) as usize;
        let ny = ((yg - yb) / cy).floor() as usize;
        (cx, cy, nx, ny)
    };
    // A user's bin: the highest wall point over each cell's footprint (the same for every
    // layer of one orientation), `None` where no floor lies under the cell.
    let tops: Option<[Vec<Option<f64>>; 2]> = user.then(|| {
        [true, false].map(|along_x| {
            let (_, cy, nx, ny) = layer_cells(along_x);
            column_tops(&bin.tris, nx, ny, case.slice / nx as f64, yb, cy)
        })
    });
    w.add_mesh(bin, vec![pw]);
    baffle.lift = Some(Lift {
        start: f64::INFINITY,
        duration: case.lift_time,
        distance: case.baffle_mm * 1e-3,
        dir: V3::z(),
    });
    let mut pw_baffle = pw;
    pw_baffle.friction *= case.baffle_sliding_scale;
    let bi = w.add_mesh(baffle, vec![pw_baffle]);
    // Fixed wall beside a gate shorter than the slice; none where the openings cover x0..x1
    // (a periodic gate as long as the slice is the whole gate).
    let cheek_spans = gaps(&openings, x0, x1);
    if !cheek_spans.is_empty() {
        w.add_mesh(plates(&geo, "gate cheeks", &cheek_spans, top), vec![pw]);
    }
    if case.end_walls {
        // From behind the bin's back to past the gate, and from below the gate floor to
        // above the fill's top: a pellet in the bin cannot get round them.
        let (y0, y1, z0, z1) = (
            y_back - BOX_BEHIND,
            y_front + BOX_PAST_FRONT,
            z_low,
            top + BOX_ABOVE_TOP,
        );
        w.add_mesh(end_walls(case.slice, y0, y1, z0, z1), vec![pw]);
    }
    let spheres = case.rod.for_class(class);
    if let Some(bed) = &case.start_bed {
        let bodies = bed.bodies(spheres, case.slice, class.solid.density)?;
        if bodies.len() != pellets {
            return Err(bed.error(
                None,
                format!(
                    "it holds {} pellets of {spheres} spheres, the case fills {pellets} \
                     (--fill-g {} g of class {})",
                    bodies.len(),
                    case.fill_kg * 1e3,
                    case.class
                ),
            ));
        }
        for (c, pos, q, line) in &bodies {
            bed.check_clear(&w, c, pos, q, *line)?;
            w.add_body(c, 0, *pos, *q, V3::zeros());
        }
        return Ok((w, bi, geo));
    }
    let mut rng = Rng::new(case.seed);
    let mean_rod = Clump::rod(
        class.diameter_mean,
        class.length_mean,
        class.solid.density,
        spheres,
    );
    let draw = |rng: &mut Rng| {
        let drawn = draw_rod(class, rng, spheres);
        match case.sizes {
            PelletSizes::Drawn => drawn,
            PelletSizes::Mean => mean_rod.clone(),
        }
    };
    if case.fill == FillOrientation::Random {
        if user {
            return Err(DemError::Config(
                "--fill-orientation random needs the stock bin, not --bin-stl (the lattice \
                 fills follow a user's mesh)"
                    .into(),
            ));
        }
        let region = FillRegion {
            slice: case.slice,
            y_back,
            geo: &geo,
            z_max: top + FILL_ABOVE_TOP,
            gap: 0.05 * d_max,
            r_max: d_max / 2.0,
            end_walls: case.end_walls,
        };
        for (c, pos, q) in random_fill(&region, pellets, &mut rng, draw)? {
            w.add_body(&c, 0, pos, q, V3::zeros());
        }
        return Ok((w, bi, geo));
    }
    // The layers rise by `cell_short` up to `z_top` (the slope's range keeps the stock bin's
    // finite; a user's mesh is checked finite) and never beyond MAX_FILL_LAYERS: the loop
    // ends, with an error naming what was placed when the fill does not fit.
    let z_top = top + FILL_ABOVE_TOP;
    if !(z_top.is_finite() && cell_short > 0.0) {
        return Err(DemError::Config(format!(
            "the lattice fill's region (up to z = {z_top} m, layers {cell_short} m apart) is not \
             a finite height"
        )));
    }
    let mut placed = 0;
    let mut layer = 0usize;
    while placed < pellets {
        let z = d_max / 2.0 + gap + layer as f64 * cell_short;
        if z > z_top {
            return Err(DemError::Config(match &case.bin_stl {
                None => format!("fill of {pellets} pellets does not fit above the bin"),
                Some(stl) => format!(
                    "fill of {pellets} pellets does not fit above the bin of {} (only {placed} placed)",
                    stl.path
                ),
            }));
        }
        if layer >= MAX_FILL_LAYERS {
            return Err(DemError::Config(format!(
                "the lattice fill gave up after {MAX_FILL_LAYERS} layers (up to z = {z:.1} m) \
                 with {placed} of {pellets} pellets placed"
            )));
        }
        let along_x = layer.is_multiple_of(2);
        let (_, cy, nx, ny) = layer_cells(along_x);
        for iy in 0..ny {
            for ix in 0..nx {
                if placed >= pellets {
                    break;
                }
                let y = yb + (iy as f64 + 0.5) * cy;
                let x = (ix as f64 + 0.5) * (case.slice / nx as f64);
                let y_lo = y - cy / 2.0;
                let blocked = match &tops {
                    None => z < geo.floor_z(y_lo) + d_max / 2.0 + gap,
                    Some(t) => t[layer % 2][iy * nx + ix].is_none_or(|h| z < h + d_max / 2.0 + gap),
                };
                if blocked {
                    continue;
                }
                if fill == Fill::Count {
                    placed += 1;
                    continue;
                }
                let c = draw(&mut rng);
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

/// Whether [`build`]'s outcome (the world, or the error it refuses the case with) can depend
/// on the case's seed. Only the random fill's can: it draws every pellet's position and
/// orientation from the seed ([`random_fill`]), and whether the last pellet finds a place
/// below the region's top depends on where the others went. The lattice fills draw from the
/// seed too, but only each pellet's size (`draw_rod`) and its small yaw and tilt: whether a
/// cell takes a pellet is the `blocked` test of [`build`], on the cell's place, the bin's
/// floor (or the user's mesh's column tops), the class's largest pellet and the gap, none of
/// them drawn, and the layers go on until the count (the fill's mass over the class's mean
/// pellet, [`pellet_count`]) is placed; so whether the fill fits, and how many it placed
/// when it does not, is the same for every seed. A settled bed reads no seed.
pub fn build_depends_on_seed(case: &HopperCase) -> bool {
    case.start_bed.is_none() && case.fill == FillOrientation::Random
}

/// Builds the world of each of `cases` as [`run`] does before its first time step, and drops
/// it: the case's own [`check`], the class, the time step and the world's box, the stock
/// bin's walls or a user's STL (read, placed along x and checked against the coordinates of
/// the module header), the baffle, cheeks and end walls, and the fill (a lattice's cells
/// counted, a random fill placed, or a settled bed read, matched to the fill and checked
/// clear of the walls). A case that cannot be built is refused here, named by class,
/// opening and seed, with the build's own error, instead of when its turn comes in a table
/// (possibly hours in). Nothing is stepped or written.
///
/// Cases that build alike are built once, so that a table's pre-flight is a build per
/// class: nothing of [`build`] depends on the opening ([`check`] aside, which runs for every
/// case: `baffle_mm` is only the baffle's lift distance), and a lattice fill and a settled
/// bed do not depend on the seed ([`build_depends_on_seed`]), so one seed stands for all.
/// The lattice fill is counted, not drawn ([`Fill::Count`]), for the same outcome: in
/// release the representative 540 g cost 0.08–0.28 s per class drawn and under a
/// millisecond counted. The random fill does depend on the seed and costs a full fill (in
/// release 0.2–0.6 s per class for the representative 540 g, and more for a fill that does
/// not fit: 2.7 s to refuse 20 kg of class A), so only the first case's seed of each class
/// is built: a random fill far too large for the bin fails for every seed and is refused,
/// but one at the edge of what the bin holds may fit one seed and not another, and then the
/// other seed's case still fails when it is built. The case named is the first of `cases`
/// whose build fails.
pub fn preflight(cases: &[HopperCase]) -> Result<(), DemError> {
    let db = MaterialDb::paper();
    let mut built: Vec<HopperCase> = Vec::new();
    for c in cases {
        check(c)?;
        // The case with what the pre-flight does not tell apart cleared: the opening, and
        // the seed (see above for the random fill).
        let alike = HopperCase {
            baffle_mm: 0.0,
            seed: 0,
            ..c.clone()
        };
        if built.contains(&alike) {
            continue;
        }
        if let Err(e) = build_filled(c, &db, Fill::Count) {
            let problem = match e {
                DemError::Config(m) => m,
                e => e.to_string(),
            };
            let alike = if build_depends_on_seed(c) {
                "every opening of the class builds alike with this seed"
            } else {
                "every opening and seed of the class builds alike"
            };
            return Err(DemError::Config(format!(
                "the case class {} at {} mm, seed {} cannot be built ({alike}), so no case was \
                 run: {problem}",
                c.class, c.baffle_mm, c.seed
            )));
        }
        built.push(alike);
    }
    Ok(())
}

/// The gate's openings over the walls' x extent [x0, x1]: the whole of it without a gate
/// length; else the gate centred in the slice, and in a periodic slice its images one period
/// either side too, so that the pad beyond the slice's edge shows what lies across the
/// boundary. Ascending, touching openings merged (a periodic gate as long as the slice is
/// the whole of it).
fn gate_openings(case: &HopperCase, x0: f64, x1: f64) -> Vec<(f64, f64)> {
    if case.gate <= 0.0 {
        return vec![(x0, x1)];
    }
    let (g0, g1) = (
        0.5 * (case.slice - case.gate),
        0.5 * (case.slice + case.gate),
    );
    let shifts: &[f64] = if case.end_walls {
        &[0.0]
    } else {
        &[-case.slice, 0.0, case.slice]
    };
    let mut out: Vec<(f64, f64)> = Vec::new();
    for s in shifts {
        let (a, b) = ((g0 + s).max(x0), (g1 + s).min(x1));
        if b <= a {
            continue;
        }
        match out.last_mut() {
            Some(last) if a <= last.1 => last.1 = last.1.max(b),
            _ => out.push((a, b)),
        }
    }
    out
}

/// What [x0, x1] holds beside the ascending `openings`: the fixed parts of the gate plane.
fn gaps(openings: &[(f64, f64)], x0: f64, x1: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut from = x0;
    for &(a, b) in openings {
        if a > from {
            out.push((from, a));
        }
        from = from.max(b);
    }
    if x1 > from {
        out.push((from, x1));
    }
    out
}

/// Plates in the gate plane over the x intervals `spans`, from the gate floor z = 0 to `top`
/// (the baffle's quad, [`BinGeometry::baffle`], for each), as one mesh.
fn plates(geo: &BinGeometry, name: &str, spans: &[(f64, f64)], top: f64) -> Mesh {
    let tris = spans
        .iter()
        .flat_map(|&(a, b)| geo.baffle(a, b, top).tris)
        .collect();
    Mesh::new(name, tris)
}

/// The two flat end walls of a walled slice, x = 0 and x = `slice`, over y ∈ [y0, y1] and
/// z ∈ [z0, z1] (a triangle's normal is bookkeeping only: contact normals come from closest
/// points, so both walls share one vertex order).
fn end_walls(slice: f64, y0: f64, y1: f64, z0: f64, z1: f64) -> Mesh {
    let p = V3::new;
    let tris = [0.0, slice]
        .into_iter()
        .flat_map(|x| {
            Mesh::quad(
                "end",
                p(x, y0, z0),
                p(x, y1, z0),
                p(x, y1, z1),
                p(x, y0, z1),
            )
            .tris
        })
        .collect();
    Mesh::new("ends", tris)
}

/// Where [`FillOrientation::Random`] may put pellets: the stock bin between its back wall
/// and the gate plane, above the floor, one slice long (periodic, or between end walls),
/// below `z_max`. The overlap test wraps x across the slice either way: between end walls
/// that only keeps pellets at the two ends further apart than they need be.
struct FillRegion<'a> {
    slice: f64,
    y_back: f64,
    geo: &'a BinGeometry,
    z_max: f64,
    /// Least clearance to a wall or another pellet, m.
    gap: f64,
    /// Largest sphere radius of the class (sizes the overlap grid), m.
    r_max: f64,
    /// The slice is closed by end walls at x = 0 and x = `slice` (else periodic).
    end_walls: bool,
}

impl FillRegion<'_> {
    /// Whether a sphere at `p` of radius `r` keeps the gap to the floor, the back wall, the
    /// gate plane and the top.
    fn clear_of_walls(&self, p: &V3, r: f64) -> bool {
        self.geo.above_floor(p.y, p.z) >= r + self.gap
            && p.y - r - self.gap >= self.y_back
            && p.y + r + self.gap <= self.geo.width
            && p.z + r <= self.z_max
            && (!self.end_walls || (p.x - r - self.gap >= 0.0 && p.x + r + self.gap <= self.slice))
    }
}

/// [`FillOrientation::Random`]: `n` pellets from `draw`, each at a uniformly random
/// orientation and position that clears the walls and every pellet placed before by
/// `region.gap`; the region's top starts at the gate floor and rises by half the largest
/// sphere's diameter after [`RANDOM_FILL_TRIES`] rejected draws in a row.
fn random_fill(
    region: &FillRegion,
    n: usize,
    rng: &mut Rng,
    mut draw: impl FnMut(&mut Rng) -> crate::clump::Clump,
) -> Result<Vec<(crate::clump::Clump, V3, UnitQuaternion<f64>)>, DemError> {
    use std::collections::HashMap;
    // The region's top rises by r_max after every RANDOM_FILL_TRIES rejected draws in a row
    // and the fill gives up above z_max: finitely many draws when both are finite and
    // r_max positive.
    if !(region.z_max.is_finite() && region.r_max > 0.0 && region.r_max.is_finite()) {
        return Err(DemError::Config(format!(
            "random fill: the region's top {} m and the largest sphere radius {} m must be \
             finite and the radius positive",
            region.z_max, region.r_max
        )));
    }
    let mut out = Vec::with_capacity(n);
    // Sphere grid for the overlap test: cells wider than any two radii plus the gap.
    let mut grid: HashMap<(i64, i64, i64), Vec<(V3, f64)>> = HashMap::new();
    let h = 2.0 * region.r_max + region.gap;
    let nx = ((region.slice / h).floor() as i64).max(1);
    let mut z_cap = 0.0;
    let cell = |p: &V3| {
        let ix = ((p.x.rem_euclid(region.slice)) / region.slice * nx as f64).floor() as i64;
        (
            ix.min(nx - 1),
            (p.y / h).floor() as i64,
            (p.z / h).floor() as i64,
        )
    };
    while out.len() < n {
        let c = draw(rng);
        let mut fails = 0;
        loop {
            if z_cap > region.z_max {
                return Err(DemError::Config(format!(
                    "random fill of {n} pellets does not fit above the bin (only {} placed)",
                    out.len()
                )));
            }
            // Uniform rotation (Shoemake's three-uniform construction).
            let (u1, u2, u3) = (rng.uniform(), rng.uniform(), rng.uniform());
            let tau = std::f64::consts::TAU;
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                u1.sqrt() * (tau * u3).cos(),
                (1.0 - u1).sqrt() * (tau * u2).sin(),
                (1.0 - u1).sqrt() * (tau * u2).cos(),
                u1.sqrt() * (tau * u3).sin(),
            ));
            let pos = V3::new(
                region.slice * rng.uniform(),
                region.y_back + (region.geo.width - region.y_back) * rng.uniform(),
                z_cap * rng.uniform(),
            );
            let spheres: Vec<(V3, f64)> = c
                .offsets
                .iter()
                .zip(&c.radii)
                .map(|(o, &r)| (pos + q * o, r))
                .collect();
            let clear = spheres.iter().all(|(p, r)| {
                region.clear_of_walls(p, *r) && {
                    let (ix, iy, iz) = cell(p);
                    let mut xs = [ix - 1, ix, ix + 1].map(|i| i.rem_euclid(nx));
                    xs.sort_unstable();
                    let mut free = true;
                    for (k, &cx) in xs.iter().enumerate() {
                        if k > 0 && xs[k - 1] == cx {
                            continue;
                        }
                        for cy in iy - 1..=iy + 1 {
                            for cz in iz - 1..=iz + 1 {
                                for (o, ro) in grid.get(&(cx, cy, cz)).into_iter().flatten() {
                                    let mut d = p - o;
                                    d.x -= region.slice * (d.x / region.slice).round();
                                    free &= d.norm() >= r + ro + region.gap;
                                }
                            }
                        }
                    }
                    free
                }
            });
            if clear {
                for (p, r) in spheres {
                    grid.entry(cell(&p)).or_default().push((p, r));
                }
                out.push((c, pos, q));
                break;
            }
            fails += 1;
            if fails >= RANDOM_FILL_TRIES {
                fails = 0;
                z_cap += region.r_max;
            }
        }
    }
    Ok(out)
}

/// How long nothing may pass the monitoring zone before the flow counts as stalled, s.
pub const STALL_S: f64 = 0.3;
/// Below this speed (the settling criterion's) every pellet still above the gate, a stalled
/// bed is at rest: a standing arch.
pub const REST_SPEED: f64 = 0.05;

/// Whether the flow has stalled: the gate fully open for more than [`STALL_S`] and nothing
/// through the zone in the last [`STALL_S`] of `samples` (0.02 s apart, cumulative mass).
///
/// The clog rule of [`run`] is a stall with more than 10 % of the mass above the gate at
/// rest (every pellet above the gate slower than [`REST_SPEED`]: a standing arch); the run
/// stops there. A pause of bursty flow while the bed still moves is not a clog, even at
/// the end of the window (the steady rate then includes the pause): in a 40 mm slice,
/// pauses of 0.3 s that the flow recovers from are common (docs/dem.md, "Clogging rule"),
/// and the earlier rule (any 0.3 s pause) stopped and marked those runs.
pub fn stalled(samples: &[(f64, f64)], lift_time: f64) -> bool {
    let n = (STALL_S / SAMPLE_DT).round() as usize;
    let Some(&(t, cum)) = samples.last() else {
        return false;
    };
    t > lift_time + STALL_S && samples.len() > n && cum - samples[samples.len() - 1 - n].1 < 1e-12
}

/// Largest speed of the active pellets not yet through the zone.
fn max_speed_above_gate(w: &World, passed: &[bool]) -> f64 {
    not_passed(w, passed)
        .map(|b| b.vel.norm())
        .fold(0.0, f64::max)
}

/// The pellets still in the simulation that have not yet passed the monitoring zone.
fn not_passed<'a>(w: &'a World, passed: &'a [bool]) -> impl Iterator<Item = &'a Body> {
    w.bodies
        .iter()
        .zip(passed)
        .filter(|(b, p)| b.active && !**p)
        .map(|(b, _)| b)
}

/// A report on a discharge in progress (see [`run_observed`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowProgress {
    /// Time since the baffle began to lift, s.
    pub t: f64,
    /// Mass through the monitoring zone so far, kg (the slice's).
    pub passed_kg: f64,
    /// Mass of the bed at the opening, kg (the slice's).
    pub total_kg: f64,
    /// Mean rate since the previous report, scaled to the trough's length, kg/s.
    pub recent_rate_kg_s: f64,
    /// Wall time since the run began (fill and settle included), s.
    pub wall_s: f64,
}

/// Runs one case: settle, open, monitor; `threads` for the pipeline.
pub fn run(case: &HopperCase, threads: usize) -> Result<Discharge, DemError> {
    run_observed(case, threads, 0.0, &mut |_| {})
}

/// [`run`], calling `observe` at the opening (flow time 0, after the fill and settle) and
/// then every `every_s` of flow time (not at all when `every_s` is not positive). The
/// observer only reads: the run is the same with or without it.
pub fn run_observed(
    case: &HopperCase,
    threads: usize,
    every_s: f64,
    observe: &mut dyn FnMut(&FlowProgress),
) -> Result<Discharge, DemError> {
    run_with_frames(case, threads, every_s, observe, None)
}

/// [`run_observed`], also offering `frames` the world at the opening (flow time 0) and after
/// every sample (it writes those its interval asks for). Frames only read: the run is the same
/// with or without them.
pub fn run_with_frames(
    case: &HopperCase,
    threads: usize,
    every_s: f64,
    observe: &mut dyn FnMut(&FlowProgress),
    mut frames: Option<&mut crate::dump::Frames>,
) -> Result<Discharge, DemError> {
    let t_wall = std::time::Instant::now();
    let db = MaterialDb::paper();
    let (mut w, baffle, geo) = build(case, &db)?;
    w.set_threads(threads)?;
    let every = ((SAMPLE_DT / w.cfg.dt).round() as u64).max(1);
    // Settle: until every pellet is slower than 5 cm/s, at most 1 s.
    super::settle(&mut w, SETTLE_SPEED, SETTLE_MAX_S, every)?;
    let t_open = w.time;
    if let Some(l) = w.meshes[baffle].lift.as_mut() {
        l.start = t_open;
    }
    let y_zone = geo.width + ZONE_PAST_GATE;
    let mass_total: f64 = w.bodies.iter().filter(|b| b.active).map(|b| b.mass).sum();
    let mut passed = vec![false; w.bodies.len()];
    // (1e-9: 0.12 / 0.01 is 11.999... in floating point.)
    let x_bands = ((case.slice / BED_TOP_BAND + 1e-9).floor() as usize).max(1);
    let mut by_x = vec![0.0; x_bands];
    let mut first_pass: Option<f64> = None;
    let mut last_pass = 0.0;
    let mut samples = vec![(0.0, 0.0)];
    let mut cum = 0.0;
    let mut clogged = false;
    let mut next_report = (every_s > 0.0).then_some((every_s, 0.0, 0.0));
    // The first report is the opening itself: a long fill and settle shows when it ends.
    if next_report.is_some() {
        observe(&FlowProgress {
            t: 0.0,
            passed_kg: 0.0,
            total_kg: mass_total,
            recent_rate_kg_s: 0.0,
            wall_s: t_wall.elapsed().as_secs_f64(),
        });
    }
    let frame_slack = 0.5 * every as f64 * w.cfg.dt;
    if let Some(f) = frames.as_deref_mut() {
        f.offer(&w, 0.0, frame_slack)?;
    }
    loop {
        w.run(every)?;
        let t = w.time - t_open;
        if let Some(f) = frames.as_deref_mut() {
            f.offer(&w, t, frame_slack)?;
        }
        for (k, b) in w.bodies.iter().enumerate() {
            if !passed[k] && (!b.active || b.pos.y > y_zone) {
                passed[k] = true;
                cum += b.mass;
                let band = (b.pos.x / BED_TOP_BAND).floor().max(0.0) as usize;
                by_x[band.min(x_bands - 1)] += b.mass;
                first_pass.get_or_insert(t);
                last_pass = t;
            }
        }
        samples.push((t, cum));
        if let Some((at, t_prev, cum_prev)) = next_report
            && t >= at - 1e-9
        {
            observe(&FlowProgress {
                t,
                passed_kg: cum,
                total_kg: mass_total,
                recent_rate_kg_s: (cum - cum_prev) / (t - t_prev).max(1e-12) * TROUGH_LENGTH
                    / case.slice,
                wall_s: t_wall.elapsed().as_secs_f64(),
            });
            next_report = Some((at + every_s, t, cum));
        }
        let left = mass_total - cum;
        // Clogging (see `stalled`): a stall with the bed at rest ends the run.
        if left > 0.1 * mass_total
            && stalled(&samples, case.lift_time)
            && max_speed_above_gate(&w, &passed) < REST_SPEED
        {
            clogged = true;
            break;
        }
        if left < 0.05 * mass_total || t >= case.max_flow_time {
            break;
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
        bed_top_mm: bed_top(&w, &passed, geo.width),
        passed_by_x_g: by_x
            .iter()
            .enumerate()
            .map(|(k, m)| {
                let hi = if k + 1 == x_bands {
                    case.slice
                } else {
                    (k + 1) as f64 * BED_TOP_BAND
                };
                (500.0 * (k as f64 * BED_TOP_BAND + hi), 1e3 * m)
            })
            .collect(),
    })
}

/// How long after the baffle's stroke the steady-rate window starts, s: the spill of the
/// pile standing in front of the gate is over by then.
pub const STEADY_DELAY_S: f64 = 0.1;
/// The fewest samples the steady rate's slope is fitted to. A line through two points fits
/// them exactly whatever the flow did between them (two samples are one 0.02 s difference,
/// a single burst or pause); three are the fewest whose least-squares line has a residual,
/// so a slope over them is a fit and not one difference.
pub const STEADY_MIN_SAMPLES: usize = 3;
/// The share of the bed's mass after which samples leave the steady window: the emptying
/// bed's tail flows slower.
pub const STEADY_MASS_SHARE: f64 = 0.8;

/// The samples the steady rate is fitted to: from [`STEADY_DELAY_S`] after the baffle's
/// stroke (`lift_time`) until [`STEADY_MASS_SHARE`] of the bed's mass has passed.
pub fn steady_window(samples: &[(f64, f64)], lift_time: f64, mass_total: f64) -> Vec<(f64, f64)> {
    let t0 = lift_time + STEADY_DELAY_S;
    samples
        .iter()
        .cloned()
        .filter(|s| s.0 >= t0 && s.1 <= STEADY_MASS_SHARE * mass_total)
        .collect()
}

/// Whether [`steady_rate`] of these samples is the fitted steady rate: the window held
/// [`STEADY_MIN_SAMPLES`]. Otherwise it is the mean rate over the whole flow, the opening
/// stroke included, which is no steady rate (`rate_run::aggregate` refuses such an entry).
pub fn rate_is_steady(samples: &[(f64, f64)], lift_time: f64, mass_total: f64) -> bool {
    steady_window(samples, lift_time, mass_total).len() >= STEADY_MIN_SAMPLES
}

/// The shortest flow window (`max_flow_time`, `--max-flow-s`) whose steady window can hold
/// [`STEADY_MIN_SAMPLES`] samples for a baffle stroke of `lift_time`, s: the window's start
/// ([`STEADY_DELAY_S`] after the stroke) plus [`STEADY_MIN_SAMPLES`] sample intervals. A run
/// records samples until the first at or past its flow window, so `STEADY_MIN_SAMPLES − 1`
/// intervals would hold them when the start falls on a sample; the one interval more holds
/// them wherever the 0.02 s sample grid falls against the start, and however the run's
/// interval (a whole number of steps, within half a step of [`SAMPLE_DT`]) and the clock's
/// rounding move the samples. (A bed that passes [`STEADY_MASS_SHARE`] of its mass before
/// then still has no steady rate: that depends on the fill, not on the window.)
pub fn min_flow_time(lift_time: f64) -> f64 {
    lift_time + STEADY_DELAY_S + STEADY_MIN_SAMPLES as f64 * SAMPLE_DT
}

/// Steady rate: least-squares slope of the cumulative mass through the zone over the whole
/// flow after the baffle has finished lifting plus [`STEADY_DELAY_S`] (the spill of the pile
/// standing in front of the gate), up to [`STEADY_MASS_SHARE`] of the bed's mass
/// ([`steady_window`]), when that window holds [`STEADY_MIN_SAMPLES`].
///
/// A bed that drained before the window has the mean rate over the whole flow instead, the
/// opening stroke included ([`rate_is_steady`] tells the two apart): a figure for a single
/// `discharge`, not a steady rate (a rate table refuses it).
///
/// (An earlier estimator fitted only the samples between 15 % and 65 % of the passed mass;
/// on these short, intermittent flows it picked single bursts and gave replicate SDs of
/// 30–100 %; docs/dem.md keeps its table for the record.)
pub fn steady_rate(samples: &[(f64, f64)], lift_time: f64, mass_total: f64) -> f64 {
    let win = steady_window(samples, lift_time, mass_total);
    if win.len() >= STEADY_MIN_SAMPLES {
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
    use crate::scenario::liggghts::StartBed;

    /// Cumulative samples every 0.02 s from 0 to `t_end`, with `rate` kg/s except inside
    /// `pause` (start, end).
    fn series(t_end: f64, rate: f64, pause: (f64, f64)) -> Vec<(f64, f64)> {
        let mut v = vec![(0.0, 0.0)];
        let n = (t_end / SAMPLE_DT).round() as usize;
        for k in 1..=n {
            let t = k as f64 * SAMPLE_DT;
            let (_, m) = v[k - 1];
            let flowing = !(t > pause.0 + 1e-9 && t <= pause.1 + 1e-9);
            v.push((t, if flowing { m + rate * SAMPLE_DT } else { m }));
        }
        v
    }

    #[test]
    fn a_bin_slope_outside_the_stock_bins_range_is_refused_before_the_fill() {
        // The lower end: the fill region's top (the long wall plus FILL_ABOVE_TOP) is a 1 s
        // free fall above the gate floor.
        let (lo, hi) = slope_range_deg();
        assert_eq!(hi, 90.0);
        let want = (0.25f64 / (0.5 * 9.81 - FILL_ABOVE_TOP - 0.2))
            .atan()
            .to_degrees();
        assert!(
            (lo - want).abs() < 1e-12 && (lo - 3.308).abs() < 1e-3,
            "{lo}"
        );
        let top = BinGeometry::seed(lo).long_wall() + FILL_ABOVE_TOP;
        assert!(
            (top - 0.5 * 9.81 * SETTLE_MAX_S.powi(2)).abs() < 1e-9,
            "{top}"
        );
        for ok in [lo + 1e-9, 27.0, 60.0, 63.0, 65.0, 89.99] {
            check_slope(ok).unwrap();
        }
        for bad in [
            0.0,
            -0.0,
            lo,
            3.0,
            90.0,
            90.5,
            180.0,
            -63.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            let e = check_slope(bad).unwrap_err().to_string();
            assert!(
                e.contains("--slope-deg") && e.contains(&format!("got {bad}")),
                "{e}"
            );
        }
        // The case's check and its build refuse it before a pellet is placed: a slope of 0
        // used to spin in the lattice fill for ever (the floor infinitely high), and NaN to
        // fill a world of NaN walls (the random fill's loop never ended on it).
        let db = MaterialDb::paper();
        for (slope_deg, fill) in [
            (0.0, FillOrientation::Layered),
            (f64::NAN, FillOrientation::Layered),
            (f64::NAN, FillOrientation::Random),
            (-10.0, FillOrientation::Layered),
            (95.0, FillOrientation::RandomYaw),
        ] {
            let c = HopperCase {
                slope_deg,
                fill,
                ..HopperCase::dozen_pellets(1)
            };
            assert!(check(&c).is_err());
            let Err(e) = build(&c, &db) else {
                panic!("slope {slope_deg} built")
            };
            assert!(e.to_string().contains("--slope-deg"), "{e}");
        }
        // A window that never ends is refused alike.
        for t in [0.0, f64::NAN, f64::INFINITY] {
            let c = HopperCase {
                max_flow_time: t,
                ..HopperCase::dozen_pellets(1)
            };
            assert!(check(&c).unwrap_err().to_string().contains("--max-flow-s"));
        }
    }

    #[test]
    fn a_pellet_steel_surface_energy_makes_every_wall_cohesive_and_leaves_other_keys_alone() {
        let db = MaterialDb::paper();
        let base = HopperCase::representative("C", 63.0, 30.0, 1);
        // Cases without it serialize as before: their cache keys and inputs hashes hold.
        let json = serde_json::to_string(&base).unwrap();
        assert!(!json.contains("wall_surface_energy"), "{json}");
        let mut c = base.clone();
        c.wall_surface_energy = 0.22;
        c.end_walls = true;
        c.gate = 0.06;
        assert!(
            serde_json::to_string(&c)
                .unwrap()
                .contains("\"wall_surface_energy\":0.22")
        );
        // Every wall (bin, baffle, gate cheeks, end walls) gets w = 2γ; the pellet pair
        // keeps the class's γ; the plain case's walls stay without cohesion.
        let (w, ..) = build(&c, &db).unwrap();
        assert_eq!(w.wall_pair.len(), 4);
        for per_mat in &w.wall_pair {
            assert_eq!(per_mat[0].work_adhesion, 0.44);
        }
        let gamma_c = db.class("C").unwrap().surface_energy;
        assert_eq!(w.pair[0].work_adhesion, 2.0 * gamma_c);
        let (w0, ..) = build(&base, &db).unwrap();
        assert!(w0.wall_pair.iter().all(|p| p[0].work_adhesion == 0.0));
        // A negative or non-finite one is refused with the flag's name.
        c.wall_surface_energy = -0.1;
        let err = build(&c, &db).unwrap_err().to_string();
        assert!(err.contains("--wall-surface-energy"), "{err}");
    }

    #[test]
    fn a_stall_is_a_full_pause_of_stall_s_after_the_stroke() {
        let lift = 0.05;
        // Flowing: no stall.
        assert!(!stalled(&series(1.0, 0.1, (9.0, 9.0)), lift));
        // A pause of 0.30 s up to now is a stall; 0.28 s is not.
        assert!(stalled(&series(1.0, 0.1, (0.70, 1.0)), lift));
        assert!(!stalled(&series(1.0, 0.1, (0.72, 1.0)), lift));
        // A pause that the flow recovered from is no stall any more.
        assert!(!stalled(&series(1.2, 0.1, (0.5, 1.0)), lift));
        // Nothing through before the gate has been open for STALL_S is not yet a stall
        // (the first pellets need time to reach the zone).
        assert!(!stalled(&series(0.34, 0.0, (0.0, 0.34)), lift));
        assert!(stalled(&series(0.36, 0.0, (0.0, 0.36)), lift));
        assert!(!stalled(&[], lift));
    }

    #[test]
    fn a_gate_lower_than_the_pellet_arches_and_the_run_ends_at_rest() {
        // Class C (d = 6.5 mm) behind a 4 mm gate cannot pass; the bed comes to rest behind
        // it and the run stops there as clogged, long before the end of its window (had the
        // at-rest test never fired, the run would go on to the window's end). Softened 100x (10x the time
        // step) to keep the test to seconds: it checks the rule, not the rate.
        let mut c = HopperCase::representative("C", 63.0, 4.0, 1);
        c.fill_kg = 0.03;
        c.stiffness_scale = 0.01;
        c.max_flow_time = 3.0;
        let d = run(&c, 1).unwrap();
        let t_end = d.samples.last().unwrap().0;
        assert!(d.clogged && d.rate_kg_s == 0.0, "{d:?}");
        assert!(d.mass_left_kg > 0.9 * d.mass_total_kg, "{d:?}");
        assert!(t_end < 1.5, "ran to {t_end} s");
        // The bed that stands behind the gate covers it: its top in the band next to the
        // gate is above the 4 mm slot by more than a pellet diameter (6.5 mm), and the
        // bands run from the gate into the bin without leaving the 100 mm kept.
        let top = &d.bed_top_mm;
        assert!(!top.is_empty(), "{d:?}");
        assert!(top.windows(2).all(|w| w[0].0 < w[1].0), "{top:?}");
        assert!(top[0].0 == 5.0 && top[0].1 > 4.0 + 6.5, "{top:?}");
        assert!(top.last().unwrap().0 < 100.0, "{top:?}");
    }

    /// Fraction of pellets whose axis points within 45° of x, and the smallest surface gap
    /// between spheres of different pellets or between a sphere and the floor or the gate
    /// plane (bodies added at their fill positions); also the mean |axis · z|.
    fn fill_stats(case: &HopperCase) -> (usize, f64, f64, f64) {
        let db = MaterialDb::paper();
        let (w, _, geo) = build(case, &db).unwrap();
        let near_x = w
            .bodies
            .iter()
            .filter(|b| (b.q * V3::x()).x.abs() > std::f64::consts::FRAC_1_SQRT_2)
            .count();
        let up = w
            .bodies
            .iter()
            .map(|b| (b.q * V3::x()).z.abs())
            .sum::<f64>();
        let pos: Vec<V3> = (0..w.n_spheres())
            .map(|i| {
                let b = &w.bodies[w.sbody[i] as usize];
                b.pos + b.q * w.local[i]
            })
            .collect();
        let mut gap = f64::INFINITY;
        for (p, r) in pos.iter().zip(&w.radius) {
            gap = gap
                .min(geo.above_floor(p.y, p.z) - r)
                .min(geo.width - p.y - r);
            if case.end_walls {
                gap = gap.min(p.x - r).min(case.slice - p.x - r);
            }
        }
        for i in 0..pos.len() {
            for j in i + 1..pos.len() {
                if w.sbody[i] != w.sbody[j] {
                    let mut d = pos[i] - pos[j];
                    if !case.end_walls {
                        d.x -= case.slice * (d.x / case.slice).round();
                    }
                    gap = gap.min(d.norm() - w.radius[i] - w.radius[j]);
                }
            }
        }
        let n = w.bodies.len();
        (n, near_x as f64 / n as f64, gap, up / n as f64)
    }

    #[test]
    fn friction_scales_reach_the_pellet_and_wall_pairs_and_nothing_else() {
        let db = MaterialDb::paper();
        let base = HopperCase::dozen_pellets(1);
        let scaled = HopperCase {
            sliding_scale: [1.5, 2.0],
            rolling_scale: 0.5,
            baffle_sliding_scale: 0.25,
            ..base.clone()
        };
        let (w0, b0, _) = build(&base, &db).unwrap();
        let (w1, b1, _) = build(&scaled, &db).unwrap();
        assert_eq!(b0, b1);
        // The baffle's pair: the steel factor times the baffle's own.
        let (bp0, bp1) = (w0.wall_pair[b0][0], w1.wall_pair[b1][0]);
        assert!((bp0.friction - 0.30).abs() < 1e-12, "{}", bp0.friction);
        assert!(
            (bp1.friction - 0.25 * 2.0 * 0.30).abs() < 1e-12,
            "{}",
            bp1.friction
        );
        assert!((bp1.rolling_friction - 0.5 * bp0.rolling_friction).abs() < 1e-15);
        // Every other wall (`wall_pair` is per mesh, then per sphere material).
        let walls = |w: &World, b: usize| {
            w.wall_pair
                .iter()
                .enumerate()
                .filter(|(m, _)| *m != b)
                .flat_map(|(_, ps)| ps.iter().copied())
                .collect::<Vec<_>>()
        };
        let (p0, p1) = (&w0.pair[0], &w1.pair[0]);
        // materials.csv: 0.41 sliding and 0.11 rolling pellet–pellet, 0.30 and 0.12 on steel.
        assert!((p0.friction - 0.41).abs() < 1e-12, "{}", p0.friction);
        assert!((p1.friction - 1.5 * 0.41).abs() < 1e-12, "{}", p1.friction);
        assert!((p1.rolling_friction - 0.5 * 0.11).abs() < 1e-12);
        let (ws0, ws1) = (walls(&w0, b0), walls(&w1, b1));
        assert!(!ws0.is_empty() && ws0.len() == ws1.len());
        for (a, b) in ws0.iter().zip(&ws1) {
            assert!((a.friction - 0.30).abs() < 1e-12, "{}", a.friction);
            assert!((b.friction - 2.0 * 0.30).abs() < 1e-12, "{}", b.friction);
            assert!((b.rolling_friction - 0.5 * a.rolling_friction).abs() < 1e-15);
        }
        // Stiffness, damping and cohesion are untouched.
        let same = crate::contact::PairParams {
            friction: p0.friction,
            rolling_friction: p0.rolling_friction,
            ..*p1
        };
        assert_eq!(&same, p0);
    }

    #[test]
    fn every_fill_places_every_pellet_without_overlap_and_the_random_ones_have_no_preferred_axis() {
        let mut case = HopperCase::representative("C", 63.0, 28.0, 3);
        case.fill_kg = 0.05;
        let (n0, fx0, gap0, up0) = fill_stats(&case);
        case.fill = FillOrientation::RandomYaw;
        let (n1, fx1, gap1, up1) = fill_stats(&case);
        case.fill = FillOrientation::Random;
        let (n2, fx2, gap2, up2) = fill_stats(&case);
        assert!(n0 == n1 && n1 == n2, "{n0} {n1} {n2}");
        assert!(
            gap0 > 0.0 && gap1 > 0.0 && gap2 > 0.0,
            "overlap at fill: {gap0} {gap1} {gap2}"
        );
        // Layered: every other layer along x (about half, by layer sizes). Random yaw: a
        // uniform yaw puts half the pellets within 45° of x; with ~80 pellets the binomial
        // SD is 0.056, so 0.5 ± 0.2 is 3.5 SD and cannot fail by chance.
        assert!((fx1 - 0.5).abs() < 0.2, "random yaw near x: {fx1}");
        assert!(fx0 > 0.0 && fx0 < 1.0, "layered near x: {fx0}");
        // Both lattice fills lay the pellets flat (a pitch of ±0.025 rad).
        assert!(
            up0 < 0.03 && up1 < 0.03,
            "lattice fills not flat: {up0} {up1}"
        );
        // Random in 3-D: the axis is uniform on the sphere, so |axis · z| is uniform on
        // [0, 1] (mean 1/2, SD 0.289: 0.032 on ~80 pellets) and P(|axis · x| > 1/√2) is
        // 1 − 1/√2 = 0.293 (binomial SD 0.051); both bands are about 4 SD wide.
        assert!((up2 - 0.5).abs() < 0.13, "random: mean |axis · z| {up2}");
        assert!((fx2 - 0.293).abs() < 0.2, "random: near x {fx2}");
    }

    #[test]
    fn every_fill_keeps_clear_of_the_end_walls() {
        // Class A's long rods along x are the tightest fit between the walls (a cell of one
        // longest rod plus the lattice gap), class C's the widest spheres.
        for class in ["A", "C"] {
            let mut case = HopperCase::representative(class, 63.0, 28.0, 2);
            case.fill_kg = 0.05;
            case.end_walls = true;
            for fill in [
                FillOrientation::Layered,
                FillOrientation::RandomYaw,
                FillOrientation::Random,
            ] {
                case.fill = fill;
                let (n, _, gap, _) = fill_stats(&case);
                assert!(
                    n > 0 && gap > 0.0,
                    "{class} {fill:?}: {n} pellets, gap {gap}"
                );
            }
        }
    }

    #[test]
    fn end_walls_hold_the_bed_in_the_slice_and_let_it_discharge() {
        let db = MaterialDb::paper();
        let mut case = HopperCase::dozen_pellets(1);
        case.end_walls = true;
        let (mut w, _, _) = build(&case, &db).unwrap();
        assert_eq!(w.cfg.periodic_x, None);
        let ends = w.meshes.len() - 1;
        assert_eq!(w.meshes[ends].name, "ends");
        let every = ((SAMPLE_DT / w.cfg.dt).round() as u64).max(1);
        super::super::settle(&mut w, 0.05, 1.0, every).unwrap();
        // Every sphere stays between the walls, up to a Hertz overlap (a few % of d under
        // this bed's weight at its softened stiffness; 20 % of r is far beyond it): without
        // the walls, and without the period, the pellets at the slice's ends roll off the
        // floor's pad.
        let mut worst: f64 = 0.0;
        for i in 0..w.n_spheres() {
            let (x, r) = (w.sph[i].pos.x, w.radius[i]);
            worst = worst.max((r - x) / r).max((x + r - case.slice) / r);
        }
        assert!(worst < 0.2, "a sphere reaches {worst} r into an end wall");
        // The walls carry the bed: some sphere leans on them.
        let on_ends = w
            .wall_contacts()
            .iter()
            .filter(|c| (c.tri >> 20) as usize == ends)
            .count();
        assert!(on_ends > 0, "no sphere touches an end wall");
        // And the walled slice discharges through the gate like the periodic one.
        let d = run(&case, 1).unwrap();
        assert!(!d.clogged && d.rate_kg_s > 0.0, "{d:?}");
        assert!(
            d.mass_total_kg - d.mass_left_kg > 0.2 * d.mass_total_kg,
            "{d:?}"
        );
        // The bands along the trough: four of 10 mm over the 40 mm slice, centred, holding
        // every gram through.
        let centres: Vec<f64> = d.passed_by_x_g.iter().map(|b| b.0).collect();
        assert_eq!(centres, [5.0, 15.0, 25.0, 35.0]);
        let through: f64 = d.passed_by_x_g.iter().map(|b| b.1).sum();
        let want = 1e3 * (d.mass_total_kg - d.mass_left_kg);
        assert!(
            (through - want).abs() < 1e-9 * want,
            "{through} g vs {want} g"
        );
    }

    #[test]
    fn a_gate_shorter_than_the_slice_passes_pellets_through_its_opening_alone() {
        // A walled 120 mm slice with three times the dozen pellets' bed, discharged through a
        // 40 mm gate centred at x = 60 mm, and through the whole slice for comparison. The
        // gate plane beside the opening is fixed wall, so every pellet through came out
        // within [40, 80] mm: its centre, when the zone 5 mm past the gate counts it, at most
        // half a C pellet's length (8.2 mm for the mean 16.37 mm) plus a band's 10 mm
        // outside the opening. The whole slice lets pellets out beyond that band.
        let case = |gate: f64| HopperCase {
            slice: 0.12,
            fill_kg: 3.0 * 0.0072,
            end_walls: true,
            gate,
            max_flow_time: 0.2,
            ..HopperCase::dozen_pellets(3)
        };
        let db = MaterialDb::paper();
        // The cheeks are one fixed mesh in the gate plane, 2 × 2 triangles from the floor to
        // the bin's top beside the opening; the baffle spans the opening alone.
        let (w, bi, geo) = build(&case(0.04), &db).unwrap();
        let cheeks = w.meshes.iter().find(|m| m.name == "gate cheeks").unwrap();
        assert_eq!(cheeks.tris.len(), 4);
        for t in &cheeks.tris {
            for v in [t.a, t.b, t.c] {
                assert!((v.y - geo.width).abs() < 1e-12 && !(0.04 < v.x && v.x < 0.08));
            }
        }
        for t in &w.meshes[bi].tris {
            for v in [t.a, t.b, t.c] {
                assert!(
                    (0.04 - 1e-12..=0.08 + 1e-12).contains(&v.x),
                    "baffle at {v:?}"
                );
            }
        }
        let outside = |d: &Discharge| -> f64 {
            d.passed_by_x_g
                .iter()
                .filter(|(x, _)| *x < 40.0 - 8.2 - 10.0 || *x > 80.0 + 8.2 + 10.0)
                .map(|b| b.1)
                .sum()
        };
        let gated = run(&case(0.04), 1).unwrap();
        let through = 1e3 * (gated.mass_total_kg - gated.mass_left_kg);
        assert!(
            through > 2.0,
            "the 40 mm gate passed {through} g: {gated:?}"
        );
        assert_eq!(outside(&gated), 0.0, "{:?}", gated.passed_by_x_g);
        let whole = run(&case(0.0), 1).unwrap();
        assert!(outside(&whole) > 0.0, "{:?}", whole.passed_by_x_g);
        // In a periodic slice the pad beyond each edge shows the neighbouring period: a gate
        // as long as the slice is the whole gate (no cheeks), and a gate reaching into the
        // pad has its image there (openings over x0..x1 = −pad..slice + pad).
        let periodic = |gate: f64| HopperCase {
            end_walls: false,
            ..case(gate)
        };
        let (x0, x1) = (-0.035, 0.155);
        assert_eq!(gate_openings(&periodic(0.12), x0, x1), [(x0, x1)]);
        assert!(gaps(&gate_openings(&periodic(0.12), x0, x1), x0, x1).is_empty());
        let (w, _, _) = build(&periodic(0.12), &db).unwrap();
        assert!(w.meshes.iter().all(|m| m.name != "gate cheeks"));
        let o = gate_openings(&periodic(0.1), x0, x1);
        let near = |a: &[(f64, f64)], b: &[(f64, f64)]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(p, q)| (p.0 - q.0).abs() < 1e-12 && (p.1 - q.1).abs() < 1e-12)
        };
        assert!(near(&o, &[(x0, -0.01), (0.01, 0.11), (0.13, x1)]), "{o:?}");
        let g = gaps(&o, x0, x1);
        assert!(near(&g, &[(-0.01, 0.01), (0.11, 0.13)]), "{g:?}");
        // With end walls only the gate itself opens.
        assert!(near(&gate_openings(&case(0.1), x0, x1), &[(0.01, 0.11)]));
        // A gate longer than the slice is refused, naming the flag.
        let e = build(&case(0.13), &db).unwrap_err().to_string();
        assert!(e.contains("--gate-mm") && e.contains("130"), "{e}");
    }

    #[test]
    fn an_apron_carries_the_spill_past_the_gate_and_no_apron_lets_it_fall() {
        let db = MaterialDb::paper();
        // Where the pellets that left the bin are after `flow_s` of discharge: (y, lowest
        // sphere z) of each body past the monitoring zone, and the geometry.
        let spill = |apron: f64, flow_s: f64| {
            let mut case = HopperCase::dozen_pellets(1);
            case.apron = apron;
            let (mut w, baffle, geo) = build(&case, &db).unwrap();
            let every = ((SAMPLE_DT / w.cfg.dt).round() as u64).max(1);
            super::super::settle(&mut w, 0.05, 1.0, every).unwrap();
            w.meshes[baffle].lift.as_mut().unwrap().start = w.time;
            w.run((flow_s / w.cfg.dt).round() as u64).unwrap();
            let mut out = Vec::new();
            for b in &w.bodies {
                if b.active && b.pos.y > geo.width + 0.005 {
                    let first = b.first_sphere as usize;
                    let low = (first..first + b.n_spheres as usize)
                        .map(|i| w.sph[i].pos.z - w.radius[i])
                        .fold(f64::INFINITY, f64::min);
                    out.push((b.pos.y, low));
                }
            }
            (out, geo)
        };
        // The apron is part of the fixed walls, from the gate plane to its edge at z = 0.
        let mut case = HopperCase::dozen_pellets(1);
        case.apron = 0.1;
        let walls = stock_walls(&case, &db).unwrap();
        let apron: Vec<_> = walls
            .tris
            .iter()
            .filter(|t| [t.a, t.b, t.c].iter().all(|p| p.y >= 0.25 - 1e-12))
            .collect();
        assert_eq!(apron.len(), 2);
        for t in &apron {
            for p in [t.a, t.b, t.c] {
                assert!(p.z.abs() < 1e-12 && p.y <= 0.35 + 1e-12, "{p:?}");
            }
        }
        // 0.12 s after opening: without an apron what left the bin is falling below the
        // gate floor (1/2 g t² is 10 mm at 0.045 s); on a 100 mm apron it lies or slides on
        // it, its lowest point within a Hertz overlap (a few % of d at this softened
        // stiffness) of z = 0, and no pellet has reached the apron's edge.
        let (free, _) = spill(0.0, 0.12);
        assert!(
            free.iter().any(|&(_, low)| low < -0.005),
            "without an apron nothing fell: {free:?}"
        );
        let (held, geo) = spill(0.1, 0.12);
        assert!(!held.is_empty(), "nothing left the bin");
        for &(y, low) in &held {
            assert!(low > -0.1 * 6.5e-3, "a pellet sank {low} m into the apron");
            assert!(y < geo.width + 0.1, "a pellet at y = {y} is past the edge");
        }
        // A negative apron, or one with a user's bin, is refused before anything runs.
        case.apron = -0.01;
        assert!(build(&case, &db).unwrap_err().to_string().contains("apron"));
        case.apron = 0.01;
        case.bin_stl = Some(BinStl {
            path: "trough.stl".into(),
            scale: STL_SCALE_MM,
            sha256: String::new(),
        });
        let e = build(&case, &db).unwrap_err().to_string();
        assert!(e.contains("apron") && e.contains("stock bin"), "{e}");
    }

    #[test]
    fn the_preflight_s_counted_lattice_fails_as_the_build_does_and_alike_for_every_seed() {
        // The pre-flight counts a lattice fill's cells instead of drawing its pellets, and
        // builds one seed for all (build_depends_on_seed): at the edge of what the bin holds,
        // the most pellets that fit must fit with every seed, one more must fail with every
        // seed, and the build that places them must agree with the count, error and all.
        let db = MaterialDb::paper();
        let class = db.class("C").unwrap();
        let m_mean = class.solid.density * std::f64::consts::PI / 4.0
            * class.diameter_mean.powi(2)
            * class.length_mean;
        // The dozen pellets' bin cut to 25 mm next to the gate: a few hundred pellets.
        let of = |fill: FillOrientation, n: usize, seed: u64| HopperCase {
            fill,
            fill_kg: n as f64 * m_mean,
            trunc_width: 0.025,
            ..HopperCase::dozen_pellets(seed)
        };
        let text = |r: Result<(World, usize, BinGeometry), DemError>| match r {
            Ok((w, _, _)) => Ok(w.bodies.len()),
            Err(e) => Err(e.to_string()),
        };
        for fill in [FillOrientation::Layered, FillOrientation::RandomYaw] {
            assert!(!build_depends_on_seed(&of(fill, 1, 1)));
            // The most pellets the lattice holds, by bisection of the count.
            let fits = |n: usize| build_filled(&of(fill, n, 1), &db, Fill::Count).is_ok();
            let (mut lo, mut hi) = (1, 2);
            while fits(hi) {
                (lo, hi) = (hi, 2 * hi);
            }
            while hi - lo > 1 {
                let mid = (lo + hi) / 2;
                if fits(mid) { lo = mid } else { hi = mid }
            }
            assert_eq!(pellet_count(&of(fill, lo, 1), class), lo);
            for seed in [1, 2, 7] {
                for n in [lo, lo + 1] {
                    let c = of(fill, n, seed);
                    let placed = text(build(&c, &db));
                    let counted = text(build_filled(&c, &db, Fill::Count)).map(|_| n);
                    assert_eq!(placed, counted, "{fill:?} {n} pellets, seed {seed}");
                    assert_eq!(placed.is_ok(), n == lo, "{fill:?} {n} pellets, seed {seed}");
                }
            }
        }
        // A random fill depends on its seed; a settled bed does not.
        let random = of(FillOrientation::Random, 1, 1);
        assert!(build_depends_on_seed(&random));
        let bed = HopperCase {
            start_bed: Some(StartBed {
                path: "bed.dump".into(),
                sha256: String::new(),
            }),
            ..random
        };
        assert!(!build_depends_on_seed(&bed));
    }

    #[test]
    fn the_preflight_names_the_first_case_that_cannot_be_built() {
        // Openings never change a build and a lattice fill's seed does not either: a good
        // table passes; one whose second class cannot fill is refused with that class's
        // first case named; a case that fails its own check is refused whatever it
        // shares with a case built before.
        let dozen = HopperCase::dozen_pellets(1);
        let table = |classes: &[&str], template: &HopperCase| -> Vec<HopperCase> {
            let mut v = Vec::new();
            for c in classes {
                for b in [30.0, 34.0] {
                    for seed in [4, 5] {
                        v.push(HopperCase {
                            class: c.to_string(),
                            baffle_mm: b,
                            seed,
                            ..template.clone()
                        });
                    }
                }
            }
            v
        };
        preflight(&table(&["C", "B", "A"], &dozen)).unwrap();
        // The dozen pellets' bin holds about 630 g of A's lattice and 510 g of C's.
        let full = HopperCase {
            fill_kg: 0.55,
            ..dozen.clone()
        };
        let e = preflight(&table(&["A", "C"], &full))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("the case class C at 30 mm, seed 4 cannot be built")
                && e.contains("every opening and seed of the class builds alike")
                && e.contains("does not fit above the bin"),
            "{e}"
        );
        let mut cases = table(&["C"], &dozen);
        cases[3].baffle_mm = -1.0;
        let e = preflight(&cases).unwrap_err().to_string();
        assert!(e.contains("positive baffle"), "{e}");
    }

    #[test]
    fn random_fill_refuses_a_fill_that_does_not_fit() {
        // A 30 mm slice of a 20 mm bin below the domain's top (about 0.7 m) holds some
        // 0.4 l, so well under 0.5 kg at any packing of pellets of 1.1 g/cm³.
        let db = MaterialDb::paper();
        let mut case = HopperCase::representative("C", 63.0, 28.0, 1);
        case.fill = FillOrientation::Random;
        (case.slice, case.trunc_width, case.fill_kg) = (0.03, 0.02, 0.5);
        let Err(e) = build(&case, &db) else {
            panic!("0.5 kg cannot fit")
        };
        let err = e.to_string();
        assert!(
            err.contains("random fill") && err.contains("does not fit"),
            "{err}"
        );
    }

    #[test]
    fn frames_come_on_their_interval_from_the_opening_and_leave_the_run_unchanged() {
        // A real run, a few seconds in debug: 0.12 s of flow, a frame every 0.05 s.
        let case = HopperCase::dozen_pellets(3);
        let plain = run(&case, 1).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut frames = crate::dump::Frames::new(dir.path(), 0.05).unwrap();
        let seen = run_with_frames(&case, 1, 0.0, &mut |_| {}, Some(&mut frames)).unwrap();
        assert_eq!(seen.samples, plain.samples);
        assert_eq!(seen.steps, plain.steps);
        // At the opening and at the samples nearest 0.05 and 0.10 s (`ITEM: TIME`), each
        // named after its time in ms.
        let half = 0.5 * plain.samples[1].0;
        assert_eq!(frames.written.len(), 3, "{:?}", frames.written);
        for (k, f) in frames.written.iter().enumerate() {
            let text = std::fs::read_to_string(f).unwrap();
            let t: f64 = text.lines().nth(3).unwrap().parse().unwrap();
            assert!(
                plain.samples.iter().any(|s| s.0 == t),
                "{t} is not a sample"
            );
            assert!(
                (t - 0.05 * k as f64).abs() <= half + 1e-12,
                "frame {k} at {t}"
            );
            let name = f.file_name().unwrap().to_string_lossy().into_owned();
            assert_eq!(name, format!("flow_{:05}ms.dump", (t * 1e3).round()));
        }
        let first = std::fs::read_to_string(&frames.written[0]).unwrap();
        let spheres = crate::scenario::liggghts::parse_dump(&first).unwrap();
        assert_eq!(spheres.len(), plain.spheres);
    }

    #[test]
    fn progress_reports_follow_the_samples_and_leave_the_run_unchanged() {
        // A real run, a few seconds in debug.
        let case = HopperCase::dozen_pellets(3);
        let plain = run(&case, 1).unwrap();
        let mut reports = Vec::new();
        let seen = run_observed(&case, 1, 0.04, &mut |p| reports.push(*p)).unwrap();
        assert_eq!(seen.samples, plain.samples);
        assert_eq!(
            (seen.steps, seen.mass_left_kg),
            (plain.steps, plain.mass_left_kg)
        );
        assert!(plain.mass_total_kg > plain.mass_left_kg, "nothing flowed");
        // One report at the opening, with nothing through yet and the wall time of the fill
        // and settle, then one per 0.04 s of flow, each at a sample and carrying its mass.
        let times: Vec<f64> = reports.iter().map(|p| p.t).collect();
        assert_eq!(reports.len(), 4, "{times:?}");
        let open = reports.remove(0);
        assert_eq!((open.t, open.passed_kg), (0.0, 0.0));
        assert_eq!(open.total_kg, plain.mass_total_kg);
        assert!(open.wall_s > 0.0 && open.wall_s <= reports[0].wall_s);
        let mut through = 0.0;
        let mut t_prev = 0.0;
        for (k, p) in reports.iter().enumerate() {
            assert!((p.t - 0.04 * (k + 1) as f64).abs() < SAMPLE_DT, "{times:?}");
            let s = plain
                .samples
                .iter()
                .find(|s| s.0 == p.t)
                .expect("at a sample");
            assert_eq!(p.passed_kg, s.1);
            assert_eq!(p.total_kg, plain.mass_total_kg);
            // The recent rates add up to the mass through (trough scale back to the slice).
            through += p.recent_rate_kg_s * (p.t - t_prev) * case.slice / TROUGH_LENGTH;
            t_prev = p.t;
            assert!(
                (through - p.passed_kg).abs() < 1e-12,
                "{through} vs {}",
                p.passed_kg
            );
        }
        // No observer calls when reports are off.
        let mut n = 0;
        run_observed(&case, 1, 0.0, &mut |_| n += 1).unwrap();
        assert_eq!(n, 0);
    }

    /// A LIGGGHTS-style dump of `w`'s spheres (ids in the world's sphere order, lines in
    /// reverse, x wrapped into the slice), sphere i moved by `shift(i)`.
    fn dump_of(w: &World, slice: f64, shift: impl Fn(usize) -> V3) -> String {
        let mut lines = Vec::new();
        for i in 0..w.n_spheres() {
            let b = &w.bodies[w.sbody[i] as usize];
            let mut p = b.pos + b.q * w.local[i] + shift(i);
            p.x = p.x.rem_euclid(slice);
            lines.push(format!(
                "{} 1 {:.15e} {:.15e} {:.15e} {:.15e}",
                i + 1,
                p.x,
                p.y,
                p.z,
                w.radius[i]
            ));
        }
        lines.reverse();
        format!(
            "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS pp ff ff\n0 {slice}\n\
             0 1\n0 1\nITEM: ATOMS id type x y z radius\n{}\n",
            lines.len(),
            lines.join("\n")
        )
    }

    #[test]
    fn a_settled_bed_starts_every_sphere_where_the_dump_has_it_and_a_foreign_bed_is_refused() {
        let db = MaterialDb::paper();
        let case = HopperCase::dozen_pellets(5);
        let (mut w, _, _) = build(&case, &db).unwrap();
        w.run(300).unwrap();
        // Translating along the trough is a symmetry of the periodic bin: put the first
        // pellet's centre on the boundary, so that its spheres lie on both sides of it.
        let shift = V3::new(-w.bodies[0].pos.x, 0.0, 0.0);
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            StartBed::from_file(&p).unwrap()
        };
        let bed = write("bed.dump", &dump_of(&w, case.slice, |_| shift));
        let from_bed = HopperCase {
            start_bed: Some(bed.clone()),
            ..case.clone()
        };
        let (v, _, _) = build(&from_bed, &db).unwrap();
        assert_eq!(v.bodies.len(), w.bodies.len());
        assert_eq!(v.n_spheres(), w.n_spheres());
        let min_image = |d: V3| V3::new(d.x - case.slice * (d.x / case.slice).round(), d.y, d.z);
        let straddles = |x: &World, b: &Body| {
            let xs = (0..b.n_spheres).map(|k| {
                let i = (b.first_sphere + k) as usize;
                (b.pos + b.q * x.local[i]).x
            });
            xs.clone().any(|x| x < 0.0) && xs.clone().any(|x| x > 0.0)
        };
        assert!(
            straddles(&v, &v.bodies[0]),
            "the first pellet should straddle x = 0"
        );
        for (a, b) in w.bodies.iter().zip(&v.bodies) {
            // The rod rebuilt from its diameter and length has the drawn rod's mass.
            assert!(
                (a.mass - b.mass).abs() < 1e-9 * a.mass,
                "{} vs {}",
                a.mass,
                b.mass
            );
            assert!(
                b.vel.norm() == 0.0 && b.angmom.norm() == 0.0,
                "a bed starts at rest"
            );
            assert!(b.pos.x >= 0.0 && b.pos.x < case.slice);
            for k in 0..a.n_spheres {
                let (i, j) = ((a.first_sphere + k) as usize, (b.first_sphere + k) as usize);
                let pa = a.pos + a.q * w.local[i] + shift;
                let pb = b.pos + b.q * v.local[j];
                assert!(
                    min_image(pa - pb).norm() < 1e-9,
                    "sphere {i}: {pa:?} vs {pb:?}"
                );
                assert!((w.radius[i] - v.radius[j]).abs() < 1e-12);
            }
        }
        // Refused, each with its reason: a bed pressed 2 mm into the floor (every class's
        // radius is above 1.6 mm, so 0.1 r is under 0.33 mm), one sphere 0.1 mm off its rod,
        // spheres of two rods (of other sizes) swapped, and a bed of another fill.
        let sunk = write(
            "sunk.dump",
            &dump_of(&w, case.slice, |_| shift - V3::new(0.0, 0.0, 0.002)),
        );
        let off = write(
            "off.dump",
            &dump_of(&w, case.slice, |i| {
                shift + V3::new(0.0, 0.0, if i == 8 { 1e-4 } else { 0.0 })
            }),
        );
        let swapped = {
            let text = dump_of(&w, case.slice, |_| shift);
            let n = w.n_spheres();
            text.replace(&format!("\n{} 1 ", n), "\nX 1 ")
                .replace(&format!("\n{} 1 ", n - 6), &format!("\n{} 1 ", n))
                .replace("\nX 1 ", &format!("\n{} 1 ", n - 6))
        };
        let swapped = write("swapped.dump", &swapped);
        let err = |bed: &StartBed, fill_kg: f64| {
            let c = HopperCase {
                start_bed: Some(bed.clone()),
                fill_kg,
                ..case.clone()
            };
            match build(&c, &db) {
                Ok(_) => panic!("a foreign bed was accepted"),
                Err(e) => e.to_string(),
            }
        };
        let e = err(&sunk, case.fill_kg);
        assert!(
            e.contains("presses") && e.contains("line ") && e.contains("bin wall"),
            "{e}"
        );
        let e = err(&off, case.fill_kg);
        assert!(
            e.contains("sphere id 9 lies 0.08") && e.contains("off the straight"),
            "{e}"
        );
        let e = err(&swapped, case.fill_kg);
        assert!(e.contains("has radius") && e.contains("line "), "{e}");
        let e = err(&bed, 2.0 * case.fill_kg);
        assert!(
            e.contains("holds 12 pellets") && e.contains("fills 24"),
            "{e}"
        );
        // A bed and a user's bin do not go together.
        let c = HopperCase {
            start_bed: Some(bed),
            end_walls: true,
            ..case.clone()
        };
        assert!(check(&c).unwrap_err().to_string().contains("--start-bed"));
    }

    #[test]
    fn mean_sizes_give_every_pellet_the_mean_rod_in_the_drawn_case_s_places() {
        let db = MaterialDb::paper();
        let case = HopperCase::dozen_pellets(2);
        let class = db.class(&case.class).unwrap();
        let mean = Clump::rod(
            class.diameter_mean,
            class.length_mean,
            class.solid.density,
            SEED_SPHERES,
        );
        let (drawn, _, _) = build(&case, &db).unwrap();
        let (same, _, _) = build(
            &HopperCase {
                sizes: PelletSizes::Mean,
                ..case.clone()
            },
            &db,
        )
        .unwrap();
        assert_eq!(drawn.bodies.len(), same.bodies.len());
        let masses: Vec<f64> = drawn.bodies.iter().map(|b| b.mass).collect();
        assert!(
            masses
                .iter()
                .any(|m| (m - mean.mass).abs() > 1e-3 * mean.mass),
            "the drawn sizes should differ from the mean: {masses:?}"
        );
        for (a, b) in drawn.bodies.iter().zip(&same.bodies) {
            assert_eq!(b.mass, mean.mass);
            assert_eq!((a.pos, a.q), (b.pos, b.q), "the lattice places the same");
        }
        assert!(same.radius.iter().all(|&r| r == mean.radii[0]));
    }

    /// The samples of a run whose flow window is `max_flow` and whose samples come every
    /// `interval` (the run's whole number of steps, near [`SAMPLE_DT`]), recorded as `run`
    /// records them: until the first at or past the window's end; a bed of `total` kg flowing
    /// at `rate` kg/s from the start.
    fn run_samples(max_flow: f64, interval: f64, rate: f64, total: f64) -> Vec<(f64, f64)> {
        let mut v = vec![(0.0, 0.0)];
        for k in 1.. {
            let t = k as f64 * interval;
            v.push((t, (rate * t).min(total)));
            if t >= max_flow {
                break;
            }
        }
        v
    }

    #[test]
    fn the_shortest_flow_window_holds_the_fits_samples_wherever_the_sample_grid_falls() {
        // `min_flow_time`: the window's start (STEADY_DELAY_S after the stroke) plus
        // STEADY_MIN_SAMPLES intervals. Over strokes every 10 µs from 0 to 0.1 s (every phase
        // of the 0.02 s grid against the window's start) and run intervals half a step of
        // 1e-4 s either side of 0.02 s (a soft case's step; the dozen pellets' interval is
        // 0.01988 s), a run stopped there holds its samples in the steady window. A bed
        // that never passes 80 % of its mass: only the window's length counts here.
        let (mut short, mut tried) = (0usize, 0usize);
        for interval in [SAMPLE_DT - 5e-5, SAMPLE_DT, SAMPLE_DT + 5e-5] {
            for k in 0..=10_000u32 {
                let lift = f64::from(k) * 1e-5;
                let s = run_samples(min_flow_time(lift), interval, 0.1, 1.0);
                assert!(
                    rate_is_steady(&s, lift, 1.0),
                    "stroke {lift} s, interval {interval} s: {:?}",
                    steady_window(&s, lift, 1.0)
                );
                assert!((steady_rate(&s, lift, 1.0) - 0.1).abs() < 1e-9);
                // One interval less (the fewest when the start falls on a sample) is not
                // always enough: where the run's interval is longer than 0.02 s, a start just
                // before a sample leaves two.
                let fewer = lift + STEADY_DELAY_S + (STEADY_MIN_SAMPLES - 1) as f64 * SAMPLE_DT;
                let s = run_samples(fewer, interval, 0.1, 1.0);
                tried += 1;
                short += usize::from(!rate_is_steady(&s, lift, 1.0));
            }
        }
        assert!(short > 0 && short < tried / 10, "{short} of {tried}");
        // A flow window that ends where the steady window starts (the reviewer's ended
        // before it) leaves the steady window one sample or two: no fit.
        for k in (0..=10_000u32).step_by(97) {
            let lift = f64::from(k) * 1e-5;
            let s = run_samples(lift + STEADY_DELAY_S, SAMPLE_DT, 0.1, 1.0);
            assert!(!rate_is_steady(&s, lift, 1.0), "stroke {lift} s");
        }
    }

    #[test]
    fn a_bed_that_drains_before_the_steady_window_has_the_mean_rate_and_is_told_apart() {
        // 10 g at 0.5 kg/s from the opening: 80 % (8 g) has passed by 0.016 s, long before
        // the window's start at 0.15 s (stroke 0.05 s): the rate is the mean over the whole
        // flow (every sample to the window's end), and it says so.
        let lift = 0.05;
        let drained = run_samples(0.3, SAMPLE_DT, 0.5, 0.01);
        assert!(!rate_is_steady(&drained, lift, 0.01));
        assert!(steady_window(&drained, lift, 0.01).is_empty());
        let mean = 0.01 / drained.last().unwrap().0;
        assert!((steady_rate(&drained, lift, 0.01) - mean).abs() < 1e-12);
        // 1 kg at the same rate lasts: the window's slope, which is the rate.
        let lasting = run_samples(0.3, SAMPLE_DT, 0.5, 1.0);
        assert!(rate_is_steady(&lasting, lift, 1.0));
        assert!((steady_rate(&lasting, lift, 1.0) - 0.5).abs() < 1e-9);
        // The window's samples are at 0.16, 0.18, 0.20 s, ...: a bed whose 80 % has passed by
        // 0.21 s keeps its fit (three samples), one whose 80 % has passed by 0.17 s not (one).
        for (t80, steady) in [(0.21, true), (0.17, false)] {
            let total = 0.5 * t80 / STEADY_MASS_SHARE;
            let s = run_samples(0.4, SAMPLE_DT, 0.5, total);
            assert_eq!(rate_is_steady(&s, lift, total), steady, "{total} kg: {s:?}");
        }
    }
}
