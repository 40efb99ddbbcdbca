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

use super::hopper::{
    BOX_ABOVE_TOP, BOX_BEHIND, BOX_PAST_FRONT, HopperCase, KILL_Z, SAMPLE_DT, SETTLE_SPEED,
    ZONE_PAST_GATE, case_dt, case_pairs, check, pellet_count, stock_geometry,
};
use crate::DemError;
use crate::clump::Clump;
use crate::contact::{ClumpContacts, RollingModel};
use crate::material::MaterialDb;
use crate::mesh::write_stl;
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
    if case.bin_stl.is_some() {
        return Err(refuse("a user's bin (--bin-stl)"));
    }
    if case.end_walls {
        return Err(refuse(
            "end walls (--end-walls); the deck's slice is periodic",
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
    if case.baffle_sliding_scale != 1.0 {
        return Err(refuse(
            "a baffle friction of its own (--baffle-sliding-scale); the deck has one steel",
        ));
    }
    let seed = liggghts_seed(case.seed)?;
    std::fs::create_dir_all(dir).map_err(|source| DemError::Io {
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
        std::fs::write(&p, text).map_err(|source| DemError::Io {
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
        c.clump_contacts = ClumpContacts::Shared;
        assert!(err(&c).contains("shared"));
        let mut c = no_cohesion("B");
        c.baffle_sliding_scale = 0.0;
        assert!(err(&c).contains("--baffle-sliding-scale"));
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
}
