//! LIGGGHTS inputs for a hopper case (`dem discharge --export-liggghts DIR`), so that the
//! representative case can be run in a second code: the stock bin's walls and baffle as STL,
//! the mean pellet as a multisphere template with the engine's mass and inertia, and the
//! case's materials, time step, fill, baffle stroke, monitoring zone and sampling as LIGGGHTS
//! variables (`case.in`), read by the deck `bench/liggghts/in.hopper`.
//!
//! Only what both codes model alike is exported; the rest is refused with the reason:
//! LIGGGHTS-PUBLIC has no JKR cohesion (γ must be 0), no directional rolling torque and no
//! shared clump contacts, and the deck has one steel type, a periodic slice and the stock
//! bin. What differs and is kept: LIGGGHTS fills by `insert/pack` (random orientations in a
//! block over the bin, then a fall; the engine's `--fill-orientation random` is the like
//! fill), and its pellets all have the mean size (the engine draws sizes from pellets.csv;
//! the classes' diameter SDs are 1–2.5 %).
//!
//! The other way round, [`StartBed`] reads the bed LIGGGHTS settled (the deck's
//! `settled.dump`) back into the engine, so that both codes can run one case from one start.

use super::hopper::{
    BOX_ABOVE_TOP, BOX_BEHIND, BOX_PAST_FRONT, HopperCase, KILL_Z, SAMPLE_DT, SETTLE_SPEED,
    ZONE_PAST_GATE, case_dt, case_pairs, check, pellet_count, stock_geometry,
};
use crate::clump::Clump;
use crate::contact::{ClumpContacts, RollingModel};
use crate::material::MaterialDb;
use crate::mesh::write_stl;
use crate::{DemError, V3};
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// How long LIGGGHTS may settle, s: the engine's [`super::hopper::SETTLE_MAX_S`] from its bottom-up fill,
/// plus the fall from `insert/pack`'s block (about 0.3 s from its top, 5 cm above the long
/// wall's) and the rebound.
pub const SETTLE_MAX_S_LIGGGHTS: f64 = 3.0;

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct HopperExport {
    pub files: Vec<PathBuf>,
    pub pellets: usize,
    pub spheres_per_pellet: usize,
    pub dt: f64,
    /// `insert/pack`'s seed for the case's seed (LIGGGHTS wants a prime above 10,000).
    pub insert_seed: u64,
}

/// Largest case seed the export maps to a LIGGGHTS seed.
pub const MAX_SEED: u64 = 10_000;

/// The `n`-th prime above 1,000,000 (1 ≤ n ≤ [`MAX_SEED`]): a seed LIGGGHTS accepts (a
/// prime above 10,000 that fits its 32-bit integers), one per case seed.
pub fn liggghts_seed(n: u64) -> Result<u64, DemError> {
    if !(1..=MAX_SEED).contains(&n) {
        return Err(DemError::Config(format!(
            "--export-liggghts: seed {n}: the export takes seeds 1 to {MAX_SEED} (each maps to \
             the seed-th prime above 1,000,000 for LIGGGHTS's insert/pack)"
        )));
    }
    let is_prime = |p: u64| {
        (2..)
            .take_while(|k| k * k <= p)
            .all(|k| !p.is_multiple_of(k))
    };
    Ok((1_000_001..)
        .filter(|&p| is_prime(p))
        .nth(n as usize - 1)
        .expect("primes do not run out"))
}

fn refuse(what: &str) -> DemError {
    DemError::Config(format!(
        "--export-liggghts: {what}; the LIGGGHTS deck (bench/liggghts/in.hopper) cannot model it"
    ))
}

/// Writes `case.in`, `rod.txt`, `bin.stl` and `baffle.stl` for `case` into `dir`.
pub fn export_hopper(case: &HopperCase, dir: &Path) -> Result<HopperExport, DemError> {
    let db = MaterialDb::paper();
    let class = db.class(&case.class)?;
    check(case)?;
    let gamma = case.surface_energy.unwrap_or(class.surface_energy);
    if gamma != 0.0 {
        return Err(refuse(&format!(
            "γ = {gamma} J/m² (LIGGGHTS-PUBLIC has no JKR cohesion: pass --surface-energy 0)"
        )));
    }
    if case.wall_surface_energy != 0.0 {
        return Err(refuse(&format!(
            "a pellet-steel γ = {} J/m² (--wall-surface-energy; LIGGGHTS-PUBLIC has no JKR \
             cohesion)",
            case.wall_surface_energy
        )));
    }
    if case.bin_stl.is_some() {
        return Err(refuse("a user's bin (--bin-stl)"));
    }
    if case.start_bed.is_some() {
        return Err(refuse(
            "a settled bed to start from (--start-bed); the deck fills by insert/pack",
        ));
    }
    if case.end_walls {
        return Err(refuse(
            "end walls (--end-walls); the deck's slice is periodic",
        ));
    }
    if case.gate > 0.0 {
        return Err(refuse(
            "a gate shorter than the slice (--gate-mm); the deck's baffle spans the slice",
        ));
    }
    let rolling = match case.rolling {
        RollingModel::Cdt => "cdt",
        RollingModel::None => "off",
        RollingModel::Directional => {
            return Err(refuse(
                "the directional rolling torque (--rolling directional)",
            ));
        }
    };
    if case.clump_contacts != ClumpContacts::Spheres {
        return Err(refuse("shared clump contacts (--clump-contacts shared)"));
    }
    if case.damping_tension != crate::contact::DampingTension::Pull {
        return Err(refuse("a clamped normal force (--damping-tension clamp)"));
    }
    if case.contact_damping != crate::contact::ContactDamping::Body {
        return Err(refuse(
            "the effective-mass contact damping (--contact-damping effective)",
        ));
    }
    if case.baffle_sliding_scale != 1.0 {
        return Err(refuse(
            "a baffle friction of its own (--baffle-sliding-scale); the deck has one steel",
        ));
    }
    let seed = liggghts_seed(case.seed)?;
    std::fs::create_dir_all(dir).map_err(|source| DemError::Write {
        path: dir.display().to_string(),
        source,
    })?;
    let (pp, pw) = case_pairs(case, &db, class);
    let dt = case_dt(case, class);
    let pellets = pellet_count(case, class);
    let n = case.rod.for_class(class);
    let rod = Clump::rod(
        class.diameter_mean,
        class.length_mean,
        class.solid.density,
        n,
    );
    let (geo, _) = stock_geometry(case, class);
    let (bin, baffle) = geo.meshes(0.0, case.slice);
    let top = geo.long_wall();
    let yb = geo.back_y();
    let (_, d_max) = super::largest_pellet(class);
    let gap = 0.05 * d_max;
    let young = |s: crate::material::Solid| s.scaled(case.stiffness_scale).young();

    let mut s = String::new();
    let _ = writeln!(
        s,
        "# LIGGGHTS variables of one hopper case, written by `dem discharge --export-liggghts`\n\
         # (dem {}), read by bench/liggghts/in.hopper. SI units. The case:\n# {}",
        env!("CARGO_PKG_VERSION"),
        serde_json::to_string(&case.keyed()).unwrap_or_default()
    );
    let _ = writeln!(
        s,
        "# Pellets: {pellets} of the class's mean size ({:.2} x {:.2} mm), {n} spheres each; the engine\n\
         # draws sizes from pellets.csv. Mass is the measured cylinder's, inertia the sphere\n\
         # union's scaled to it (crate::clump::Clump::rod), as in the engine.",
        class.diameter_mean * 1e3,
        class.length_mean * 1e3
    );
    let mut var = |name: &str, value: String| {
        // `index`: substituted as written (all digits), and a command-line -var wins.
        let _ = writeln!(s, "variable {name} index {value}");
    };
    var("dt", format!("{dt:e}"));
    var("every", format!("{}", (SAMPLE_DT / dt).round() as u64));
    var("xhi", format!("{:e}", case.slice));
    // The engine's box; below the gate floor it ends at the engine's kill height, where a
    // lost sphere takes its pellet with it.
    var("ylo", format!("{:e}", yb - BOX_BEHIND));
    var(
        "yhi",
        format!("{:e}", geo.width + geo.apron + BOX_PAST_FRONT),
    );
    var("zlo", format!("{KILL_Z:e}"));
    var("zhi", format!("{:e}", top + BOX_ABOVE_TOP));
    var("skin", format!("{:e}", 0.5 * class.diameter_mean / 2.0));
    var("E_pellet", format!("{:e}", young(class.solid)));
    var("E_steel", format!("{:e}", young(db.steel)));
    var("nu_pellet", format!("{:e}", class.solid.poisson));
    var("nu_steel", format!("{:e}", db.steel.poisson));
    var("e_pp", format!("{:e}", db.pellet_pellet.restitution));
    var("e_ps", format!("{:e}", db.pellet_steel.restitution));
    var("mu_pp", format!("{:e}", pp.friction));
    var("mu_ps", format!("{:e}", pw.friction));
    var("mur_pp", format!("{:e}", pp.rolling_friction));
    var("mur_ps", format!("{:e}", pw.rolling_friction));
    var("density", format!("{:e}", class.solid.density));
    var("nspheres", format!("{n}"));
    var("mass", format!("{:e}", rod.mass));
    var("Ixx", format!("{:e}", rod.inertia.x));
    var("Iyy", format!("{:e}", rod.inertia.y));
    var("Izz", format!("{:e}", rod.inertia.z));
    var("pellets", format!("{pellets}"));
    var("seed", format!("{seed}"));
    var("fill_ylo", format!("{:e}", yb + gap));
    var("fill_yhi", format!("{:e}", geo.width - gap));
    var("fill_zlo", format!("{:e}", geo.floor_z(yb) + gap));
    var("fill_zhi", format!("{:e}", top + 0.05));
    var("settle_v2", format!("{:e}", SETTLE_SPEED * SETTLE_SPEED));
    var("settle_max", format!("{SETTLE_MAX_S_LIGGGHTS:e}"));
    var(
        "lift_v",
        format!("{:e}", case.baffle_mm * 1e-3 / case.lift_time),
    );
    var("nlift", format!("{}", (case.lift_time / dt).round() as u64));
    var(
        "nflow",
        format!(
            "{}",
            ((case.max_flow_time - case.lift_time) / dt).round() as u64
        ),
    );
    var("y_zone", format!("{:e}", geo.width + ZONE_PAST_GATE));
    let _ = writeln!(s, "variable rolling index {rolling}");

    let mut rod_txt = String::new();
    for (o, r) in rod.offsets.iter().zip(&rod.radii) {
        let _ = writeln!(rod_txt, "{:e} {:e} {:e} {:e}", o.x, o.y, o.z, r);
    }
    let write = |name: &str, text: &str| -> Result<PathBuf, DemError> {
        let p = dir.join(name);
        std::fs::write(&p, text).map_err(|source| DemError::Write {
            path: p.display().to_string(),
            source,
        })?;
        Ok(p)
    };
    let mut files = vec![write("case.in", &s)?, write("rod.txt", &rod_txt)?];
    for (name, m) in [("bin", &bin), ("baffle", &baffle)] {
        let p = dir.join(format!("{name}.stl"));
        write_stl(&p, name, &m.tris)?;
        files.push(p);
    }
    Ok(HopperExport {
        files,
        pellets,
        spheres_per_pellet: n,
        dt,
        insert_seed: seed,
    })
}

/// A settled bed from LIGGGHTS to start a hopper case from (`dem discharge --start-bed
/// FILE`): the one frame of a `dump custom` / `write_dump` with the columns `id`, `x`, `y`, `z`
/// and `radius` (any order, others ignored), as bench/liggghts/in.hopper writes it at the
/// baffle's opening. LIGGGHTS numbers a multisphere body's spheres consecutively, so ids
/// 1..n are the first rod, n+1..2n the second, and so on (checked: every group must be a
/// rigid straight rod of equal, evenly spaced spheres). Path and SHA-256 of the bytes are
/// kept so that the case, and a rate table's inputs hash, change when the file does.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StartBed {
    /// Path of the dump, as given.
    pub path: String,
    /// SHA-256 of the file's bytes, lower-case hex.
    pub sha256: String,
}

/// One sphere of a dump: its id, centre, radius and the file line it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DumpSphere {
    pub id: u64,
    pub pos: V3,
    pub radius: f64,
    pub line: usize,
}

/// Largest distance of a dumped sphere from the rigid rod rebuilt from its group, as a
/// fraction of its radius. LIGGGHTS places a body's spheres from its centre and quaternion,
/// so a group of one body fits to rounding (1e-12 m with the deck's `%.12e`; 5e-7 m with
/// LIGGGHTS's default `%g`, under 1e-3 of any class's radius); a sphere of another body is
/// off by a good part of a radius.
pub const ROD_FIT: f64 = 1e-3;

/// Deepest overlap of a dumped sphere with a wall of the case, as a fraction of its radius.
/// A settled bed presses into the steel by Hertz overlaps of order 1e-3 of r; a bed settled
/// in another bin (slope, width, opening) overlaps the case's walls by far more.
pub const WALL_OVERLAP_MAX: f64 = 0.1;

/// The rods of a bed: (clump, centre, orientation, line of the rod's first sphere).
pub type BedBodies = Vec<(Clump, V3, nalgebra::UnitQuaternion<f64>, usize)>;

impl StartBed {
    /// Reads the file and records its hash (it is parsed and checked when the case is built).
    pub fn from_file(path: &Path) -> Result<Self, DemError> {
        let path = path.display().to_string();
        let sha256 = super::hopper::sha256_hex(&super::hopper::read_case_file(&path)?);
        Ok(StartBed { path, sha256 })
    }

    /// The error `problem` at `line` (or the whole file) of this bed.
    pub fn error(&self, line: Option<usize>, problem: String) -> DemError {
        DemError::Bed {
            path: self.path.clone(),
            line,
            problem,
        }
    }

    /// Reads the file (checking it is still the file that was hashed) and parses its spheres.
    pub fn spheres(&self) -> Result<Vec<DumpSphere>, DemError> {
        let bytes = super::hopper::read_case_file(&self.path)?;
        if let Some(problem) = super::hopper::changed_since(&bytes, &self.sha256) {
            return Err(self.error(None, problem));
        }
        let text = String::from_utf8(bytes)
            .map_err(|e| self.error(None, format!("not UTF-8 text: {e}")))?;
        parse_dump(&text).map_err(|(line, problem)| self.error(line, problem))
    }

    /// The bed's rods of `per_pellet` spheres, in a periodic slice of length `slice` along x
    /// (centres wrapped into `[0, slice)`), with the mass of the measured cylinder of their
    /// diameter and length at `density` (as [`Clump::rod`] gives every rod of the engine).
    pub fn bodies(
        &self,
        per_pellet: usize,
        slice: f64,
        density: f64,
    ) -> Result<BedBodies, DemError> {
        rods(&self.spheres()?, per_pellet, slice, density)
            .map_err(|(line, problem)| self.error(line, problem))
    }

    /// Refuses a rod that leaves the world's box or presses into one of its walls by more
    /// than [`WALL_OVERLAP_MAX`] of a sphere's radius: the bed was not settled in this case.
    pub fn check_clear(
        &self,
        w: &crate::World,
        c: &Clump,
        pos: &V3,
        q: &nalgebra::UnitQuaternion<f64>,
        line: usize,
    ) -> Result<(), DemError> {
        let (lo, hi) = (w.cfg.lo, w.cfg.hi);
        for (k, (o, &r)) in c.offsets.iter().zip(&c.radii).enumerate() {
            let p = pos + q * o;
            if p.y < lo.y || p.y > hi.y || p.z < lo.z || p.z > hi.z {
                return Err(self.error(
                    Some(line),
                    format!(
                        "sphere {} of this rod, at y = {:.4} m, z = {:.4} m, lies outside the \
                         case's box (y {:.4} to {:.4} m, z {:.4} to {:.4} m)",
                        k + 1,
                        p.y,
                        p.z,
                        lo.y,
                        hi.y,
                        lo.z,
                        hi.z
                    ),
                ));
            }
            for m in &w.meshes {
                for t in &m.tris {
                    let depth = r - (p - t.closest(&p).0).norm();
                    if depth > WALL_OVERLAP_MAX * r {
                        return Err(self.error(
                            Some(line),
                            format!(
                                "sphere {} of this rod presses {:.3} mm into the case's {} \
                                 wall (at most {} of its radius, {:.3} mm): the bed was not \
                                 settled in this case's bin",
                                k + 1,
                                depth * 1e3,
                                m.name,
                                WALL_OVERLAP_MAX,
                                WALL_OVERLAP_MAX * r * 1e3
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// The spheres of a dump's one frame (sorted by id), or the line and the problem.
pub fn parse_dump(text: &str) -> Result<Vec<DumpSphere>, (Option<usize>, String)> {
    let lines: Vec<&str> = text.lines().collect();
    let items: Vec<usize> = (0..lines.len())
        .filter(|&k| lines[k].starts_with("ITEM: ATOMS"))
        .collect();
    let header = match items.as_slice() {
        [] => return Err((None, "no `ITEM: ATOMS` line: not a LIGGGHTS dump".into())),
        [h] => *h,
        [_, second, ..] => {
            return Err((
                Some(second + 1),
                format!(
                    "a second frame ({} in all): the bed is one frame (write_dump)",
                    items.len()
                ),
            ));
        }
    };
    let expected = (0..header)
        .find(|&k| lines[k].starts_with("ITEM: NUMBER OF ATOMS"))
        .and_then(|k| lines.get(k + 1).map(|l| (k + 2, l.trim())))
        .map(|(n, l)| {
            l.parse::<usize>()
                .map_err(|_| (Some(n), format!("number of atoms `{l}` is not a count")))
        })
        .transpose()?;
    let cols: Vec<&str> = lines[header]["ITEM: ATOMS".len()..]
        .split_whitespace()
        .collect();
    let col = |name: &str| {
        cols.iter().position(|c| *c == name).ok_or((
            Some(header + 1),
            format!("no `{name}` column (the bed needs id, x, y, z and radius; has {cols:?})"),
        ))
    };
    let [ci, cx, cy, cz, cr] = [col("id")?, col("x")?, col("y")?, col("z")?, col("radius")?];
    let mut out = Vec::new();
    for (k, l) in lines.iter().enumerate().skip(header + 1) {
        let line = k + 1;
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() != cols.len() {
            return Err((
                Some(line),
                format!("{} fields, the header names {}", f.len(), cols.len()),
            ));
        }
        let num = |c: usize| {
            f[c].parse::<f64>().ok().filter(|v| v.is_finite()).ok_or((
                Some(line),
                format!("`{}` = `{}` is not a finite number", cols[c], f[c]),
            ))
        };
        let id = f[ci].parse::<u64>().map_err(|_| {
            (
                Some(line),
                format!("id `{}` is not a positive integer", f[ci]),
            )
        })?;
        let radius = num(cr)?;
        if radius <= 0.0 {
            return Err((Some(line), format!("radius {radius} is not positive")));
        }
        out.push(DumpSphere {
            id,
            pos: V3::new(num(cx)?, num(cy)?, num(cz)?),
            radius,
            line,
        });
    }
    if let Some(n) = expected
        && n != out.len()
    {
        return Err((
            None,
            format!(
                "the header announces {n} atoms, the frame holds {}",
                out.len()
            ),
        ));
    }
    out.sort_by_key(|s| s.id);
    if let Some(w) = out.windows(2).find(|w| w[0].id == w[1].id) {
        return Err((Some(w[1].line), format!("id {} appears twice", w[1].id)));
    }
    Ok(out)
}

/// Groups spheres (sorted by id) into rigid rods of `n` spheres each, rebuilding each rod as
/// the engine's [`Clump::rod`] of their diameter and length, centred on their mean in a
/// periodic slice of length `slice` along x; checks that every sphere lies where the rod
/// puts it (within [`ROD_FIT`] of its radius).
pub fn rods(
    spheres: &[DumpSphere],
    n: usize,
    slice: f64,
    density: f64,
) -> Result<BedBodies, (Option<usize>, String)> {
    if n < 2 || !spheres.len().is_multiple_of(n) {
        return Err((
            None,
            format!(
                "{} spheres do not make whole rods of {n} spheres (the case's rod)",
                spheres.len()
            ),
        ));
    }
    // LIGGGHTS maps atoms back into its periodic box, [0, xhi) along x, when it rebuilds its
    // neighbour lists, so between rebuilds an atom can lie outside by up to half the skin
    // (the deck's skin is half a radius): allow one radius.
    if let Some(s) = spheres
        .iter()
        .find(|s| !(-s.radius..=slice + s.radius).contains(&s.pos.x))
    {
        return Err((
            Some(s.line),
            format!(
                "sphere id {} at x = {} m lies outside the case's periodic slice, 0 to {slice} m \
                 (--slice-mm): the bed was settled in another slice",
                s.id, s.pos.x
            ),
        ));
    }
    let unwrap = |x: f64, x0: f64| x - slice * ((x - x0) / slice).round();
    let mut out = Vec::with_capacity(spheres.len() / n);
    for g in spheres.chunks(n) {
        let r = g[0].radius;
        if let Some(s) = g.iter().find(|s| (s.radius - r).abs() > ROD_FIT * r) {
            return Err((
                Some(s.line),
                format!(
                    "sphere id {} has radius {} where its rod's first (id {}) has {r}: the \
                     engine's rods are of equal spheres",
                    s.id, s.radius, g[0].id
                ),
            ));
        }
        let x0 = g[0].pos.x;
        let p: Vec<V3> = g
            .iter()
            .map(|s| V3::new(unwrap(s.pos.x, x0), s.pos.y, s.pos.z))
            .collect();
        let centre = p.iter().sum::<V3>() / n as f64;
        let axis = p[n - 1] - p[0];
        let span = axis.norm();
        let c = Clump::rod(2.0 * r, span + 2.0 * r, density, n);
        // The rod's body x axis from the first sphere to the last (Clump::rod's offsets rise
        // along x from sphere 1 to sphere n).
        let q = nalgebra::UnitQuaternion::rotation_between(&V3::x(), &axis).unwrap_or_else(|| {
            nalgebra::UnitQuaternion::from_axis_angle(&V3::z_axis(), std::f64::consts::PI)
        });
        // The sphere farthest from where the rod puts it (one stray sphere also moves the
        // mean, so the worst one names it).
        let (s, off) = g
            .iter()
            .zip(p.iter().zip(&c.offsets))
            .map(|(s, (pk, o))| (s, (centre + q * o - pk).norm()))
            .fold((&g[0], 0.0), |a, b| if b.1 > a.1 { b } else { a });
        if off > ROD_FIT * r {
            return Err((
                Some(s.line),
                format!(
                    "sphere id {} lies {:.4} mm off the straight, evenly spaced rod of ids {} \
                     to {}: the ids do not group into the case's rods of {n} spheres",
                    s.id,
                    off * 1e3,
                    g[0].id,
                    g[n - 1].id
                ),
            ));
        }
        let mut centre = centre;
        centre.x = centre.x.rem_euclid(slice);
        out.push((c, centre, q, g[0].line));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::parse_stl;

    fn vars(text: &str) -> std::collections::HashMap<String, String> {
        text.lines()
            .filter_map(|l| l.strip_prefix("variable "))
            .filter_map(|l| {
                let mut f = l.split_whitespace();
                let name = f.next()?.to_string();
                f.next()?;
                Some((name, f.collect::<Vec<_>>().join(" ")))
            })
            .collect()
    }

    fn no_cohesion(class: &str) -> HopperCase {
        let mut c = HopperCase::representative(class, 63.0, 30.0, 2);
        c.surface_energy = Some(0.0);
        c
    }

    #[test]
    fn the_export_carries_the_engines_case_walls_and_pellet() {
        let dir = tempfile::tempdir().unwrap();
        let case = no_cohesion("C");
        let e = export_hopper(&case, dir.path()).unwrap();
        let db = MaterialDb::paper();
        let class = db.class("C").unwrap();
        let v = vars(&std::fs::read_to_string(dir.path().join("case.in")).unwrap());
        let num = |k: &str| v[k].parse::<f64>().unwrap();
        // The time step, fill and materials are the engine's for this case.
        let (world, _, geo) = crate::scenario::hopper::build(&case, &db).unwrap();
        assert_eq!(num("dt"), world.cfg.dt);
        assert_eq!(num("pellets") as usize, world.bodies.len());
        assert_eq!(e.pellets, world.bodies.len());
        // E = 2G(1 + ν) of pellets.csv and steel.csv.
        assert!((num("E_pellet") / (2.0 * 12.22e6 * 1.4) - 1.0).abs() < 1e-12);
        assert!((num("E_steel") / (2.0 * 700e6 * 1.3) - 1.0).abs() < 1e-12);
        assert_eq!(
            [num("mu_pp"), num("mu_ps"), num("mur_pp"), num("mur_ps")],
            [0.41, 0.30, 0.11, 0.12]
        );
        assert_eq!(num("y_zone"), geo.width + 0.005);
        assert_eq!(num("lift_v"), 0.030 / 0.05);
        assert_eq!(v["rolling"], "cdt");
        // Seed 2 is the second prime above a million.
        assert_eq!(num("seed") as u64, 1_000_033);
        // The template: the mean pellet's six spheres, the engine's mass and inertia.
        let rod = Clump::rod(class.diameter_mean, class.length_mean, 1100.0, 6);
        assert_eq!(num("mass"), rod.mass);
        assert_eq!(
            [num("Ixx"), num("Iyy"), num("Izz")],
            [rod.inertia.x, rod.inertia.y, rod.inertia.z]
        );
        let rows: Vec<Vec<f64>> = std::fs::read_to_string(dir.path().join("rod.txt"))
            .unwrap()
            .lines()
            .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), 6);
        for (row, (o, r)) in rows.iter().zip(rod.offsets.iter().zip(&rod.radii)) {
            assert_eq!(row, &vec![o.x, o.y, o.z, *r]);
        }
        // The walls are the stock bin's over one period, read back from the STL (written
        // with ten significant digits: under 1 nm on these sub-metre coordinates).
        let (bin, baffle) = geo.meshes(0.0, case.slice);
        for (name, m) in [("bin", bin), ("baffle", baffle)] {
            let tris = parse_stl(
                &std::fs::read(dir.path().join(format!("{name}.stl"))).unwrap(),
                1.0,
            )
            .unwrap();
            assert_eq!(tris.len(), m.tris.len(), "{name}");
            for (a, b) in tris.iter().zip(&m.tris) {
                assert!((a.a - b.a).norm() + (a.b - b.b).norm() + (a.c - b.c).norm() < 3e-9);
            }
        }
    }

    #[test]
    fn what_the_deck_cannot_model_is_refused_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let err = |c: &HopperCase| export_hopper(c, dir.path()).unwrap_err().to_string();
        // The paper's γ: LIGGGHTS-PUBLIC has no JKR.
        let paper = HopperCase::representative("C", 63.0, 30.0, 1);
        assert!(
            err(&paper).contains("--surface-energy 0"),
            "{}",
            err(&paper)
        );
        let mut c = no_cohesion("B");
        c.rolling = RollingModel::Directional;
        assert!(err(&c).contains("directional"));
        let mut c = no_cohesion("B");
        c.end_walls = true;
        assert!(err(&c).contains("--end-walls"));
        let mut c = no_cohesion("B");
        c.gate = 0.06;
        assert!(err(&c).contains("--gate-mm"));
        let mut c = no_cohesion("B");
        c.clump_contacts = ClumpContacts::Shared;
        assert!(err(&c).contains("shared"));
        let mut c = no_cohesion("B");
        c.baffle_sliding_scale = 0.0;
        assert!(err(&c).contains("--baffle-sliding-scale"));
        let mut c = no_cohesion("B");
        c.wall_surface_energy = 0.22;
        assert!(err(&c).contains("--wall-surface-energy"));
        // The case's own checks come first, as in a run.
        let mut c = no_cohesion("B");
        c.baffle_mm = 0.0;
        assert!(err(&c).contains("positive baffle"));
        // Nothing was written by a refused export.
        assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
        // Without rolling friction the deck turns it off; scaled friction is exported scaled.
        let mut c = no_cohesion("B");
        c.rolling = RollingModel::None;
        c.sliding_scale = [0.5, 1.5];
        export_hopper(&c, dir.path()).unwrap();
        let v = vars(&std::fs::read_to_string(dir.path().join("case.in")).unwrap());
        assert_eq!(v["rolling"], "off");
        assert_eq!(v["mu_pp"].parse::<f64>().unwrap(), 0.41 * 0.5);
        assert_eq!(v["mu_ps"].parse::<f64>().unwrap(), 0.30 * 1.5);
    }

    #[test]
    fn liggghts_seeds_are_distinct_primes_above_ten_thousand() {
        let s: Vec<u64> = (1..=5).map(|n| liggghts_seed(n).unwrap()).collect();
        assert_eq!(s, [1_000_003, 1_000_033, 1_000_037, 1_000_039, 1_000_081]);
        assert!(liggghts_seed(MAX_SEED).unwrap() < i32::MAX as u64);
        for bad in [0, MAX_SEED + 1] {
            let e = liggghts_seed(bad).unwrap_err().to_string();
            assert!(e.contains(&format!("seed {bad}")), "{e}");
        }
    }

    /// Two rods of three spheres (r = 1 mm, 2 mm apart along x and y), as a dump.
    const TWO_RODS: &str = "ITEM: TIMESTEP\n7\nITEM: NUMBER OF ATOMS\n6\n\
        ITEM: BOX BOUNDS pp ff ff\n0 0.1\n0 1\n0 1\nITEM: ATOMS id type x y z radius\n\
        4 1 0.05 0.30 0.01 0.001\n\
        1 1 0.098 0.20 0.01 0.001\n\
        2 1 0.000 0.20 0.01 0.001\n\
        3 1 0.002 0.20 0.01 0.001\n\
        5 1 0.05 0.302 0.01 0.001\n\
        6 1 0.05 0.304 0.01 0.001\n";

    #[test]
    fn a_dump_reads_into_rods_across_the_periodic_boundary() {
        let spheres = parse_dump(TWO_RODS).unwrap();
        assert_eq!(
            spheres.iter().map(|s| (s.id, s.line)).collect::<Vec<_>>(),
            [(1, 11), (2, 12), (3, 13), (4, 10), (5, 14), (6, 15)]
        );
        let rods = rods(&spheres, 3, 0.1, 1000.0).unwrap();
        assert_eq!(rods.len(), 2);
        // The first rod straddles x = 0 (spheres at −2, 0 and +2 mm): centred on 0, along x.
        let (c, pos, q, line) = &rods[0];
        assert!(
            pos.x.abs() < 1e-12 || (pos.x - 0.1).abs() < 1e-12,
            "{pos:?}"
        );
        assert!(((q * V3::x()).x - 1.0).abs() < 1e-12);
        assert_eq!(*line, 11);
        // Diameter 2 mm, length 6 mm: the measured cylinder's mass, as Clump::rod gives.
        let want = Clump::rod(0.002, 0.006, 1000.0, 3);
        assert!((c.mass - want.mass).abs() < 1e-15 && c.radii == want.radii);
        // The second lies along y.
        let (_, pos, q, _) = &rods[1];
        assert!((pos - V3::new(0.05, 0.302, 0.01)).norm() < 1e-12);
        assert!(((q * V3::x()).y - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_dump_that_is_not_one_frame_of_the_case_s_rods_is_refused_with_the_line() {
        let parse_err = |text: &str| parse_dump(text).unwrap_err();
        let two_frames = format!("{TWO_RODS}{TWO_RODS}");
        assert_eq!(parse_err(&two_frames).0, Some(24));
        assert!(parse_err(&two_frames).1.contains("second frame"));
        let (line, e) = parse_err(&TWO_RODS.replace(" radius", ""));
        assert!(
            line == Some(9) && e.contains("no `radius` column"),
            "{line:?} {e}"
        );
        let (line, e) = parse_err(&TWO_RODS.replace("0.302", "nan"));
        assert!(
            line == Some(14) && e.contains("`y` = `nan`"),
            "{line:?} {e}"
        );
        let (line, e) = parse_err(&TWO_RODS.replace("\n5 1", "\n3 1"));
        assert!(
            line == Some(14) && e.contains("id 3 appears twice"),
            "{line:?} {e}"
        );
        let (line, e) = parse_err(&TWO_RODS.replace("ATOMS\n6", "ATOMS\n7"));
        assert!(line.is_none() && e.contains("announces 7 atoms"), "{e}");
        let (_, e) = parse_err(&TWO_RODS.replace("6 1 0.05 0.304 0.01 0.001", "6 1 0.05"));
        assert!(e.contains("3 fields, the header names 6"), "{e}");
        let spheres = parse_dump(TWO_RODS).unwrap();
        let (_, e) = rods(&spheres, 4, 0.1, 1000.0).unwrap_err();
        assert!(e.contains("whole rods of 4"), "{e}");
        let (line, e) = rods(&spheres, 3, 0.08, 1000.0).unwrap_err();
        assert!(
            line == Some(11) && e.contains("outside the case's periodic slice"),
            "{e}"
        );
        // A rod bent at its middle sphere.
        let bent = parse_dump(&TWO_RODS.replace("5 1 0.05 0.302", "5 1 0.051 0.302")).unwrap();
        let (line, e) = rods(&bent, 3, 0.1, 1000.0).unwrap_err();
        assert!(
            line == Some(14) && e.contains("sphere id 5 lies"),
            "{line:?} {e}"
        );
    }
}
