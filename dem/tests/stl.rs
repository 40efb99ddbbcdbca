//! A user's own bin from an STL file (`--bin-stl`): the stock bin's own walls written as an
//! STL (in mm) give the same fill and the same discharge as the parametric walls; bad files
//! give errors that name the file and the problem (a facet without exactly three vertices
//! by its line, a binary file by its declared and actual sizes); a fill under a roof far above
//! gives up after its layer bound; the CLI flags parse; and the rate table's inputs hash
//! follows the STL's bytes while cases without an STL keep their old hash.

use clap::Parser;
use dem::cli::{DemArgs, DemCommand};
use dem::material::MaterialDb;
use dem::mesh::{Triangle, write_stl};
use dem::rate_run::RatesRequest;
use dem::scenario::hopper::{self, BinStl, HopperCase};
use dem::{DemError, V3};
use std::path::{Path, PathBuf};

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    args: DemArgs,
}

/// Writes triangles (in m) as an ASCII STL in mm.
fn write_mm(path: &Path, tris: &[Triangle], shift: V3) {
    let mm: Vec<Triangle> = tris
        .iter()
        .map(|t| Triangle {
            a: (t.a + shift) * 1e3,
            b: (t.b + shift) * 1e3,
            c: (t.c + shift) * 1e3,
            n: t.n,
        })
        .collect();
    write_stl(path, "bin", &mm).unwrap();
}

fn seed_stl(dir: &Path, case: &HopperCase) -> PathBuf {
    let db = MaterialDb::paper();
    let walls = hopper::stock_walls(case, &db).unwrap();
    let f = dir.join("seed-bin.stl");
    write_mm(&f, &walls.tris, V3::zeros());
    f
}

/// The case with the stock walls written to an STL in `dir`.
fn as_stl(dir: &Path, case: &HopperCase) -> HopperCase {
    let f = seed_stl(dir, case);
    HopperCase {
        bin_stl: Some(BinStl::from_file(&f, 1e-3).unwrap()),
        ..case.clone()
    }
}

#[test]
fn stock_bin_as_stl_fills_like_the_parametric_bin() {
    // The same pellets (same random draws, so the same cells accepted in the same order) at
    // the same places, for the tiny case and for the rate table's representative bin (class
    // A, 100 mm next to the gate) with 40 g in a 40 mm slice (about 230 pellets in layers
    // over the whole sloping floor; the full 540 g in 120 mm only adds layers and length and
    // costs seconds in debug).
    // The STL holds 10 significant digits in mm (5e-11 m) and mm → m rounds by an ulp, so
    // positions agree to far better than 1 nm but not bitwise.
    let db = MaterialDb::paper();
    let representative = HopperCase {
        fill_kg: 0.04,
        slice: 0.04,
        ..HopperCase::representative("A", 63.0, 28.0, 1)
    };
    for (param, n) in [
        (HopperCase::dozen_pellets(3), Some(12)),
        (representative, None),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let user = as_stl(dir.path(), &param);
        let (wp, _, _) = hopper::build(&param, &db).unwrap();
        let (wu, _, _) = hopper::build(&user, &db).unwrap();
        if let Some(n) = n {
            assert_eq!(wp.bodies.len(), n);
        }
        assert!(wp.bodies.len() > 10);
        // Several layers: the fill is stacked over the floor, not one row.
        let (z0, z1) = wp.bodies.iter().fold((f64::MAX, f64::MIN), |(a, b), x| {
            (a.min(x.pos.z), b.max(x.pos.z))
        });
        assert!(z1 - z0 > 0.01, "{z0} .. {z1}");
        assert_eq!(wu.bodies.len(), wp.bodies.len());
        assert_eq!(wu.n_spheres(), wp.n_spheres());
        for (a, b) in wp.bodies.iter().zip(&wu.bodies) {
            assert_eq!(a.mass, b.mass);
            assert!((a.pos - b.pos).norm() < 1e-9, "{:?} vs {:?}", a.pos, b.pos);
        }
    }
}

#[test]
fn random_fill_is_refused_with_a_user_bin() {
    // The random fill tests clearance against the stock bin's planes; a user's mesh gets
    // a lattice fill, and the error says so.
    let dir = tempfile::tempdir().unwrap();
    let case = HopperCase {
        fill: hopper::FillOrientation::Random,
        ..as_stl(dir.path(), &HopperCase::dozen_pellets(1))
    };
    let err = hopper::build(&case, &MaterialDb::paper())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("--fill-orientation random") && err.contains("--bin-stl"),
        "{err}"
    );
}

#[test]
fn stock_bin_as_stl_discharges_like_the_parametric_bin() {
    let dir = tempfile::tempdir().unwrap();
    let param = HopperCase::dozen_pellets(3);
    let user = as_stl(dir.path(), &param);
    let dp = hopper::run(&param, 1).unwrap();
    let du = hopper::run(&user, 1).unwrap();
    let passed = |d: &hopper::Discharge| d.mass_total_kg - d.mass_left_kg;
    eprintln!(
        "parametric: {:e} of {:e} kg passed, {} steps; STL: {:e} kg passed, largest sample difference {:e} kg; {:.1} + {:.1} s",
        passed(&dp),
        dp.mass_total_kg,
        dp.steps,
        passed(&du),
        dp.samples
            .iter()
            .zip(&du.samples)
            .map(|(a, b)| (a.1 - b.1).abs())
            .fold(0.0, f64::max),
        dp.wall_seconds,
        du.wall_seconds
    );
    assert_eq!(dp.mass_total_kg, du.mass_total_kg);
    assert_eq!((dp.clogged, dp.steps), (du.clogged, du.steps));
    assert!(passed(&dp) > 0.2 * dp.mass_total_kg && dp.mass_left_kg > 0.0);
    // Mass through the zone, every 0.02 s sample: the runs start from walls and pellets
    // 1e-10 m apart and the contact dynamics may amplify that, so a pellet may cross the
    // zone one sample earlier or later: at most one pellet (the heaviest, 3 SD above the
    // mean size) on the other side at any sample. A wrong wall (a missing floor, a shifted
    // gate, a misplaced fill) moves many pellets. (Measured here: identical samples. A 50-
    // pellet release run at shear moduli × 0.02 over 0.3 s, walls from an STL with 1e-9 m
    // round-off, differed by exactly one pellet at 7 of 16 samples and not at the end.)
    let db = MaterialDb::paper();
    let c = db.class("C").unwrap();
    let d_max = c.diameter_mean + 3.0 * c.diameter_sd;
    let l_max = c.length_mean + 3.0 * c.length_sd;
    let m_max = c.solid.density * std::f64::consts::PI / 4.0 * d_max * d_max * l_max;
    assert_eq!(dp.samples.len(), du.samples.len());
    for (a, b) in dp.samples.iter().zip(&du.samples) {
        assert_eq!(a.0, b.0);
        assert!(
            (a.1 - b.1).abs() <= m_max,
            "at {} s: parametric {} kg, STL {} kg",
            a.0,
            a.1,
            b.1
        );
    }
}

/// Two triangles of the quad a-b-c-d (mm).
fn quad(a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]) -> Vec<Triangle> {
    let v = |p: [f64; 3]| V3::new(p[0], p[1], p[2]) * 1e-3;
    [
        Triangle::new(v(a), v(b), v(c)),
        Triangle::new(v(a), v(c), v(d)),
    ]
    .into_iter()
    .flatten()
    .collect()
}

#[test]
fn fill_of_a_stepped_trough_stays_above_its_floor_and_inside_its_walls() {
    // A user's trough unlike the stock bin: a flat floor at z = 0 for y ∈ [200, 250] mm
    // (the gate at 250), a 30 mm step up at y = 200, a floor at z = 30 mm back to a vertical
    // wall at y = 150 mm, 300 mm high; 140 mm long along x (the slice is 40 mm, so the mesh
    // is shifted to centre it). A wall STL with a stale `trunc_width` in the case: the mesh,
    // not the parameter, sets the back.
    let dir = tempfile::tempdir().unwrap();
    let (xa, xb) = (-60.0, 80.0);
    let mut tris = Vec::new();
    tris.extend(quad(
        [xa, 200.0, 0.0],
        [xb, 200.0, 0.0],
        [xb, 250.0, 0.0],
        [xa, 250.0, 0.0],
    ));
    tris.extend(quad(
        [xa, 200.0, 0.0],
        [xa, 200.0, 30.0],
        [xb, 200.0, 30.0],
        [xb, 200.0, 0.0],
    ));
    tris.extend(quad(
        [xa, 150.0, 30.0],
        [xb, 150.0, 30.0],
        [xb, 200.0, 30.0],
        [xa, 200.0, 30.0],
    ));
    tris.extend(quad(
        [xa, 150.0, 30.0],
        [xa, 150.0, 300.0],
        [xb, 150.0, 300.0],
        [xb, 150.0, 30.0],
    ));
    let f = dir.path().join("stepped.stl");
    write_mm(&f, &tris, V3::new(100e-3, 0.0, 0.0));
    let case = HopperCase {
        trunc_width: 0.2,
        bin_stl: Some(BinStl::from_file(&f, 1e-3).unwrap()),
        ..HopperCase::dozen_pellets(2)
    };
    let case = HopperCase {
        fill_kg: 0.03,
        ..case
    };
    let db = MaterialDb::paper();
    let (w, _, _) = hopper::build(&case, &db).unwrap();
    assert_eq!(w.bodies.len(), 50);
    let floor = |y0: f64, y1: f64| if y0 < 0.2 && y1 > 0.15 { 0.03 } else { 0.0 };
    let (mut low, mut high) = (0, 0);
    for i in 0..w.n_spheres() {
        let b = &w.bodies[w.sbody[i] as usize];
        let (p, r) = (b.pos + b.q * w.local[i], w.radius[i]);
        assert!(
            p.y - r > 0.15 && p.y + r < 0.25,
            "sphere {i} at y = {} outside the walls",
            p.y
        );
        // The gap is 0.15 d_max ≈ 1 mm; the pellets' small tilt takes < 0.5 mm of it.
        assert!(
            p.z - r > floor(p.y - r, p.y + r) + 0.5e-3,
            "sphere {i} at {p:?} in or below the floor"
        );
        if p.z < 0.03 {
            low += 1;
        }
        if p.y + r < 0.2 {
            high += 1;
        }
    }
    assert!(
        low > 0 && high > 0,
        "fill did not use both floors: {low} low, {high} high spheres"
    );
}

#[test]
fn a_roof_far_above_the_fill_ends_the_lattice_fill_after_its_layer_bound() {
    // The stepped trough's flat floor and back wall under a roof 1000 km up: no lattice cell
    // is clear of the roof below it, so the fill climbs towards it layer by layer (1e11
    // layers: the loop used to run for ever) and now gives up after MAX_FILL_LAYERS.
    let dir = tempfile::tempdir().unwrap();
    let (xa, xb) = (-60.0, 80.0);
    let roof = 1e9;
    let mut tris = Vec::new();
    tris.extend(quad(
        [xa, 150.0, 0.0],
        [xb, 150.0, 0.0],
        [xb, 250.0, 0.0],
        [xa, 250.0, 0.0],
    ));
    tris.extend(quad(
        [xa, 150.0, 0.0],
        [xa, 150.0, 300.0],
        [xb, 150.0, 300.0],
        [xb, 150.0, 0.0],
    ));
    tris.extend(quad(
        [xa, 150.0, roof],
        [xb, 150.0, roof],
        [xb, 250.0, roof],
        [xa, 250.0, roof],
    ));
    let f = dir.path().join("roofed.stl");
    write_mm(&f, &tris, V3::new(100e-3, 0.0, 0.0));
    let case = HopperCase {
        bin_stl: Some(BinStl::from_file(&f, 1e-3).unwrap()),
        ..HopperCase::dozen_pellets(2)
    };
    let t0 = std::time::Instant::now();
    let e = err_text(hopper::build(&case, &MaterialDb::paper()));
    assert!(
        e.contains(&format!("gave up after {} layers", hopper::MAX_FILL_LAYERS))
            && e.contains("0 of 12 pellets placed"),
        "{e}"
    );
    assert!(t0.elapsed().as_secs() < 30, "{:?}", t0.elapsed());
}

#[test]
fn malformed_stl_files_are_refused_with_the_line_or_the_sizes() {
    // The reviewer's probes, as small files: ASCII facets of two and four vertices
    // (grouped in threes across facets, they used to make two triangles), a vertex missing
    // mid-file (reported "at end of file"), a loop without endloop, and binary files whose
    // facet count does not match their size (the extra facets used to be dropped silently).
    let dir = tempfile::tempdir().unwrap();
    let facet = |vs: &[&str]| {
        let mut s = String::from(" facet normal 0 0 0\n  outer loop\n");
        for v in vs {
            s += &format!("   vertex {v}\n");
        }
        s + "  endloop\n endfacet\n"
    };
    let solid = |facets: &[String]| format!("solid bin\n{}endsolid bin\n", facets.concat());
    let (a, b, c, d) = (
        "-200 150 50.9525",
        "320 150 50.9525",
        "320 250 0",
        "-200 250 0",
    );
    let good = [facet(&[a, b, c]), facet(&[a, c, d])];
    let files = [
        (
            "shifted.stl",
            solid(&[facet(&[a, b]), facet(&[a, c, d, a])]),
            "line 6: the loop of line 3 has 2 vertices",
        ),
        (
            "dropmid.stl",
            solid(&[good[0].clone(), facet(&[a, c]), good[1].clone()]),
            "line 13: the loop of line 10 has 2 vertices",
        ),
        (
            "noendloop.stl",
            solid(&[good[0].replace("  endloop\n", ""), good[1].clone()]),
            "line 7: endfacet before the endloop of the loop of line 3",
        ),
    ];
    for (name, text, want) in files {
        let f = dir.path().join(name);
        std::fs::write(&f, text).unwrap();
        let e = err_text(BinStl::from_file(&f, 1e-3).unwrap().triangles());
        assert!(e.contains(name) && e.contains(want), "{e}");
    }
    let f = dir.path().join("good.stl");
    std::fs::write(&f, solid(&good)).unwrap();
    assert_eq!(
        BinStl::from_file(&f, 1e-3)
            .unwrap()
            .triangles()
            .unwrap()
            .len(),
        2
    );
    // Binary: four facets' bytes (284) under the counts 4, 2, 10 and 0.
    let binary = |count: u32| {
        let mut bytes = b"solid exported by CAD".to_vec();
        bytes.resize(80, b' ');
        bytes.extend(count.to_le_bytes());
        for k in 0..4 {
            let y = 150.0 + 10.0 * k as f32;
            for v in [
                0.0f32, 0.0, 1.0, -200.0, y, 50.0, 320.0, y, 50.0, 320.0, 250.0, 0.0,
            ] {
                bytes.extend(v.to_le_bytes());
            }
            bytes.extend([0u8, 0]);
        }
        bytes
    };
    for (count, want) in [(4, None), (2, Some(184)), (10, Some(584)), (0, Some(84))] {
        let f = dir.path().join(format!("bin_{count}.stl"));
        std::fs::write(&f, binary(count)).unwrap();
        let tris = BinStl::from_file(&f, 1e-3).unwrap().triangles();
        match want {
            None => assert_eq!(tris.unwrap().len(), 4),
            Some(want) => {
                let e = err_text(tris);
                assert!(
                    e.contains(&format!("bin_{count}.stl"))
                        && e.contains(&format!("declares {count} facets"))
                        && e.contains(&format!("= {want} bytes"))
                        && e.contains("holds 284 bytes"),
                    "{e}"
                );
            }
        }
    }
}

fn err_text(r: Result<impl std::fmt::Debug, DemError>) -> String {
    r.unwrap_err().to_string()
}

#[test]
fn bad_stl_files_give_errors_naming_file_and_problem() {
    let dir = tempfile::tempdir().unwrap();
    let db = MaterialDb::paper();
    let case = HopperCase::dozen_pellets(1);
    let with = |f: &Path| {
        let stl = BinStl::from_file(f, 1e-3)?;
        hopper::build(
            &HopperCase {
                bin_stl: Some(stl),
                ..case.clone()
            },
            &db,
        )
        .map(|_| ())
    };
    // Garbage bytes.
    let g = dir.path().join("garbage.stl");
    std::fs::write(
        &g,
        (0..200u32)
            .map(|i| (i * 37 % 251) as u8)
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let e = err_text(with(&g));
    assert!(e.contains("garbage.stl") && e.contains("declares"), "{e}");
    // Empty file.
    let z = dir.path().join("empty.stl");
    std::fs::write(&z, b"").unwrap();
    let e = err_text(with(&z));
    assert!(e.contains("empty.stl") && e.contains("empty"), "{e}");
    // Missing file.
    let e = err_text(with(&dir.path().join("none.stl")));
    assert!(e.contains("none.stl"), "{e}");
    // The stock walls 30 mm back from the gate: the box misses the gate plane.
    let walls = hopper::stock_walls(&case, &db).unwrap();
    let back = dir.path().join("short.stl");
    write_mm(&back, &walls.tris, V3::new(0.0, -0.03, 0.0));
    let e = err_text(with(&back));
    assert!(e.contains("short.stl") && e.contains("gate plane"), "{e}");
    // Only the back wall (vertical) and the apron past the gate: nothing under the fill.
    let upright: Vec<Triangle> = walls
        .tris
        .iter()
        .filter(|t| t.n.z.abs() < 1e-9)
        .cloned()
        .chain(Triangle::new(
            V3::new(-0.1, 0.25, 0.0),
            V3::new(0.2, 0.25, 0.0),
            V3::new(0.2, 0.3, 0.0),
        ))
        .collect();
    let wall = dir.path().join("wall.stl");
    write_mm(&wall, &upright, V3::zeros());
    let e = err_text(with(&wall));
    assert!(
        e.contains("wall.stl") && e.contains("no triangle under"),
        "{e}"
    );
    // The whole bin 20 mm up: the gate floor is not at z = 0.
    let up = dir.path().join("raised.stl");
    write_mm(&up, &walls.tris, V3::new(0.0, 0.0, 0.02));
    let e = err_text(with(&up));
    assert!(
        e.contains("raised.stl") && e.contains("z = 20.05 mm") && e.contains("must be at z = 0"),
        "{e}"
    );
    // Too short along the trough for the slice and its pad.
    let short_x = dir.path().join("stub.stl");
    let stub: Vec<Triangle> = walls
        .tris
        .iter()
        .map(|t| {
            let squeeze = |v: V3| V3::new(v.x * 0.1, v.y, v.z);
            Triangle::new(squeeze(t.a), squeeze(t.b), squeeze(t.c)).unwrap()
        })
        .collect();
    write_mm(&short_x, &stub, V3::zeros());
    let e = err_text(with(&short_x));
    assert!(e.contains("stub.stl") && e.contains("along x"), "{e}");
    // The file changed after its hash was taken (the case would no longer match its key).
    let f = seed_stl(dir.path(), &case);
    let stl = BinStl::from_file(&f, 1e-3).unwrap();
    let mut bytes = std::fs::read(&f).unwrap();
    bytes.extend(b"\n");
    std::fs::write(&f, bytes).unwrap();
    let e = err_text(stl.triangles());
    assert!(e.contains("seed-bin.stl") && e.contains("changed"), "{e}");
    // A non-positive scale.
    let e = err_text(BinStl::from_file(&f, 0.0));
    assert!(e.contains("scale"), "{e}");
}

#[test]
fn stl_flags_parse_for_discharge_and_rates() {
    let c = Cli::try_parse_from([
        "x",
        "discharge",
        "--class",
        "C",
        "--baffle-mm",
        "30",
        "--bin-stl",
        "my-trough.stl",
        "--stl-scale",
        "1",
    ])
    .unwrap();
    match c.args.command {
        DemCommand::Discharge { case, .. } => {
            assert_eq!(case.bin_stl, Some(PathBuf::from("my-trough.stl")));
            assert_eq!(case.stl_scale, 1.0);
        }
        other => panic!("{other:?}"),
    }
    let r = Cli::try_parse_from([
        "x",
        "rates",
        "--class",
        "A",
        "--baffle-mm",
        "28",
        "--out",
        "t.toml",
        "--bin-stl",
        "b.stl",
    ])
    .unwrap();
    match r.args.command {
        DemCommand::Rates { case, .. } => {
            assert_eq!(case.bin_stl, Some(PathBuf::from("b.stl")));
            assert_eq!(case.stl_scale, 1e-3, "the default unit is the millimetre");
        }
        other => panic!("{other:?}"),
    }
    let none =
        Cli::try_parse_from(["x", "discharge", "--class", "A", "--baffle-mm", "28"]).unwrap();
    assert!(matches!(
        none.args.command,
        DemCommand::Discharge { case, .. } if case.bin_stl.is_none()
    ));
    assert!(
        Cli::try_parse_from([
            "x",
            "discharge",
            "--class",
            "A",
            "--baffle-mm",
            "28",
            "--stl-scale",
            "mm"
        ])
        .is_err()
    );
    // The STL sets the back of the bin: a bin width alongside it is refused (before the
    // file is read), not ignored.
    let c = Cli::try_parse_from([
        "x",
        "discharge",
        "--class",
        "A",
        "--baffle-mm",
        "28",
        "--bin-stl",
        "b.stl",
        "--width-mm",
        "80",
    ])
    .unwrap();
    let e = dem::cli::run(c.args).unwrap_err().to_string();
    assert!(e.contains("--width-mm") && e.contains("--bin-stl"), "{e}");
}

fn request(template: HopperCase) -> RatesRequest {
    RatesRequest::new(&["A", "B", "C"], &[26.0, 28.0, 30.0, 32.0, 34.0], template)
}

#[test]
fn inputs_hash_follows_the_stl_bytes_and_keeps_old_keys() {
    // Without an STL the cases serialize as before: the shipped table's recorded hash is
    // the hash of the request its recorded command describes, keyed by the engine revision
    // that computed it (the current one, 2); revision 1 keyed the same request otherwise.
    let shipped = rates::RateTable::from_toml_str(
        include_str!("../../config/rates-dem.toml"),
        "config/rates-dem.toml",
    )
    .unwrap();
    // The command recorded in the shipped table, parsed as the CLI parses it.
    let argv: Vec<&str> = std::iter::once("x")
        .chain(
            shipped
                .provenance
                .command
                .split_whitespace()
                .skip_while(|w| *w != "rates"),
        )
        .collect();
    let cli = Cli::try_parse_from(&argv).unwrap();
    let DemCommand::Rates { case, .. } = cli.args.command else {
        panic!("not a rates command: {argv:?}")
    };
    let mut t = HopperCase::representative("A", 63.0, 28.0, 1);
    case.apply(&mut t).unwrap();
    let plain = request(t.clone());
    assert!(
        !serde_json::to_string(&plain.cases())
            .unwrap()
            .contains("bin_stl")
    );
    // Recomputed at engine revision 2 in sessions 42-43 (revision 1's hash no longer).
    assert_eq!(plain.inputs_hash(), shipped.provenance.inputs_sha256);
    assert_ne!(plain.inputs_hash_at(1), shipped.provenance.inputs_sha256);
    assert_eq!(
        dem::rate_run::provenance_case(&plain, 20136),
        shipped.provenance.case,
        "provenance text of a case without STL changed"
    );
    // With an STL the hash follows the file's bytes.
    let dir = tempfile::tempdir().unwrap();
    let f = seed_stl(dir.path(), &t);
    let with = |scale: f64| HopperCase {
        bin_stl: Some(BinStl::from_file(&f, scale).unwrap()),
        ..t.clone()
    };
    let h1 = request(with(1e-3)).inputs_hash();
    assert_ne!(h1, plain.inputs_hash());
    assert_eq!(h1, request(with(1e-3)).inputs_hash(), "same file, same key");
    assert_ne!(
        h1,
        request(with(1e-2)).inputs_hash(),
        "scale not in the key"
    );
    let mut bytes = std::fs::read(&f).unwrap();
    let k = bytes.iter().position(|&b| b == b'1').unwrap();
    bytes[k] = b'2';
    std::fs::write(&f, bytes).unwrap();
    let h2 = request(with(1e-3)).inputs_hash();
    assert_ne!(h1, h2, "one changed byte of the STL kept the cache key");
    // The provenance names the STL and its hash (of the file as it is now).
    let stl_req = request(with(1e-3));
    let text = dem::rate_run::provenance_case(&stl_req, 100);
    let sha = &stl_req.template.bin_stl.as_ref().unwrap().sha256;
    assert!(
        text.contains(&f.display().to_string()) && text.contains(sha.as_str()),
        "{text}"
    );
    assert!(!text.contains("truncated"), "{text}");
    // A case with an STL round-trips through its serialization (the cache's case list).
    let c = with(1e-3);
    let back: HopperCase = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
}

/// `--baffle-mm`'s upper bound for a user's bin is the top of the walls the build keeps (the
/// triangles within the slice's reach), as the build sizes the baffle's plate: a mast 600 mm
/// tall two metres along the trough is no part of the slice's bin. Before, the whole file's
/// top was taken and an opening of up to 600 mm was accepted.
#[test]
fn the_baffle_range_of_a_user_bin_is_the_top_of_the_walls_the_build_keeps() {
    let dir = tempfile::tempdir().unwrap();
    let case = HopperCase::representative("A", 63.0, 28.0, 1);
    let db = MaterialDb::paper();
    let stock_top = hopper::baffle_range_mm(&case).unwrap().1;
    // The case with the stock walls and a vertical plate 50 mm wide and `h` mm tall at
    // x = `x` mm written to `name` as its bin.
    let with_plate = |name: &str, x: f64, h: f64| {
        let mut tris = hopper::stock_walls(&case, &db).unwrap().tris;
        tris.extend(quad(
            [x, 0.0, 0.0],
            [x, 50.0, 0.0],
            [x, 50.0, h],
            [x, 0.0, h],
        ));
        let f = dir.path().join(name);
        write_mm(&f, &tris, V3::zeros());
        HopperCase {
            bin_stl: Some(BinStl::from_file(&f, 1e-3).unwrap()),
            ..case.clone()
        }
    };
    let (lo, hi) = hopper::baffle_range_mm(&with_plate("mast.stl", 2000.0, 600.0)).unwrap();
    assert_eq!(lo, 0.0);
    assert!(
        (hi - stock_top).abs() < 1e-6,
        "{hi} mm, the stock wall {stock_top} mm"
    );
    // A taller wall inside the slice's reach does raise it.
    let (_, hi) = hopper::baffle_range_mm(&with_plate("tall.stl", 0.0, 400.0)).unwrap();
    assert!((hi - 400.0).abs() < 1e-6, "{hi}");
}
