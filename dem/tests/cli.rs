//! The rate-table plumbing without long simulations: argument parsing of `rates` and
//! `bench`, inputs hashing, aggregation (mean, SD, clogged), and the cache lookup by inputs
//! hash (a table put under the request's hash is served without simulating; any other
//! request misses it), and the per-case cache (a table assembled from stored cases, shared
//! cases between requests, a damaged entry named in the error, `discharge` served from it),
//! and `discharge`'s progress lines (a dozen-pellet run); `repose` and `drum` options and
//! their refusals; what `rates` and `discharge` refuse before any case runs (a bin slope the
//! bin cannot have, an unknown class, a duplicate opening, an unwritable cache or output);
//! and an entry that neither flowed nor clogged, named, its case kept in the cache; and a
//! case whose world cannot be built, refused by both before anything is computed or written.

use clap::Parser;
use dem::cli::{DemArgs, DemCommand};
use dem::rate_run::{RatesRequest, aggregate};
use dem::scenario::hopper::{Discharge, HopperCase};

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    args: DemArgs,
}

#[test]
fn rates_and_bench_flags_parse_as_the_issue_specifies() {
    let c = Cli::try_parse_from([
        "x",
        "rates",
        "--class",
        "A,B,C",
        "--baffle-mm",
        "26,28,30,32,34",
        "--slope-deg",
        "63",
        "--replicates",
        "3",
        "--seed",
        "5",
        "--out",
        "t.toml",
    ])
    .unwrap();
    match c.args.command {
        DemCommand::Rates {
            class,
            baffle_mm,
            slope_deg,
            replicates,
            seed,
            ..
        } => {
            assert_eq!(class, ["A", "B", "C"]);
            assert_eq!(baffle_mm, [26.0, 28.0, 30.0, 32.0, 34.0]);
            assert_eq!((slope_deg, replicates, seed), (63.0, 3, 5));
        }
        other => panic!("{other:?}"),
    }
    let b = Cli::try_parse_from([
        "x",
        "bench",
        "--case",
        "wedge",
        "--threads",
        "2",
        "--steps",
        "100",
        "--json",
    ])
    .unwrap();
    assert!(matches!(
        b.args.command,
        DemCommand::Bench {
            threads: 2,
            steps: 100,
            json: true,
            ..
        }
    ));
    assert!(
        Cli::try_parse_from(["x", "rates", "--class", "A"]).is_err(),
        "missing --baffle-mm and --out accepted"
    );
    let r =
        Cli::try_parse_from(["x", "repose", "--class", "A", "--clump-contacts", "shared"]).unwrap();
    assert!(matches!(
        r.args.command,
        DemCommand::Repose {
            model: dem::cli::ModelArgs {
                clump_contacts: Some(dem::contact::ClumpContacts::Shared),
                ..
            },
            ..
        }
    ));
}

#[test]
fn wedge_bench_reports_the_issues_keys_and_a_state_digest_that_tells_runs_apart() {
    // A small wedge (400 spheres, a short settle): the JSON carries the issue's
    // keys; one and two threads end in the same state, so their digests agree; one step
    // more gives another digest (the digest can tell two states apart).
    use dem::scenario::wedge::WedgeCase;
    let wc = WedgeCase {
        spheres: 400,
        height: 0.08,
        settle_steps: 1500,
        ..Default::default()
    };
    // The first run settles the bed and caches it; the others start from that snapshot.
    let dir = tempfile::tempdir().unwrap();
    let (a, wa) = wc.bench(1, 200, Some(dir.path())).unwrap();
    let (b, _) = wc.bench(2, 200, Some(dir.path())).unwrap();
    let (c, _) = wc.bench(1, 201, Some(dir.path())).unwrap();
    let json = serde_json::to_value(&a).unwrap();
    for key in [
        "spheres",
        "steps",
        "threads",
        "sphere_steps_per_s",
        "discharge_rate_kg_s",
    ] {
        assert!(json.get(key).is_some(), "no `{key}` in {json}");
    }
    assert_eq!((a.spheres, a.steps, a.threads, b.threads), (400, 200, 1, 2));
    assert!(a.sphere_steps_per_s > 0.0 && a.sphere_steps > 0);
    assert!(wa.n_contacts() > 0, "the settled bed has no contacts");
    assert_eq!(a.state_digest.len(), 16);
    assert_eq!(
        a.state_digest, b.state_digest,
        "serial and parallel runs differ"
    );
    assert_ne!(a.state_digest, c.state_digest);
    let (ps, _) = wa.slot_counts();
    assert!(ps >= wa.n_contacts(), "fewer candidate slots than contacts");
}

#[test]
fn drum_options_parse_and_refuse_bad_values_before_simulating() {
    let r = Cli::try_parse_from([
        "x",
        "drum",
        "--class",
        "C",
        "--rpm",
        "5",
        "--lifters",
        "0",
        "--target-deg",
        "40",
    ])
    .unwrap();
    assert!(matches!(
        &r.args.command,
        DemCommand::Drum {
            rpm: Some(v),
            lifters: Some(0),
            target_deg: Some(t),
            ..
        } if *v == 5.0 && *t == 40.0
    ));
    // The calibration's stopping rule: the seed's by default, a threshold when given, and
    // neither without a target to calibrate to.
    let DemCommand::Drum { stop, .. } = &r.args.command else {
        unreachable!()
    };
    assert_eq!(stop.stop(), dem::scenario::repose::Stop::seed(6));
    let r = Cli::try_parse_from([
        "x",
        "drum",
        "--class",
        "C",
        "--target-deg",
        "40",
        "--converge-deg",
        "0.4",
        "--max-iter",
        "3",
    ])
    .unwrap();
    let DemCommand::Drum { stop, .. } = &r.args.command else {
        unreachable!()
    };
    assert_eq!(
        (stop.converge_deg, stop.max_iter),
        (Some(0.4), 3),
        "{stop:?}"
    );
    let e = Cli::try_parse_from(["x", "drum", "--class", "C", "--converge-deg", "0.4"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("--target-deg"), "{e}");
    // Each bad value is refused with its flag's or field's name before a pellet is placed.
    for (args, needle) in [
        (vec!["--rpm", "0"], "--rpm must be a positive number, got 0"),
        (
            vec!["--radius-mm=-5"],
            "--radius-mm must be a positive number, got -5",
        ),
        (
            vec!["--lifter-mm=-1"],
            "--lifter-mm must be at least 0, got -1",
        ),
        (vec!["--fill", "0.7"], "fill must be in (0, 0.5)"),
        (vec!["--slice-mm", "20"], "shorter than two pellet lengths"),
        (vec!["--lifter-mm", "60"], "ribs lower than half the radius"),
        (
            vec!["--lifters", "4000000000"],
            "at most one lifter per wall facet",
        ),
        (vec!["--radius-mm", "30"], "the lattice holds"),
        (vec!["--sliding-scale", "1,2,3"], "got 3 numbers"),
        // The pellet-model flags are the heap's (`cli::ModelArgs`), checked alike.
        (
            vec!["--stiffness-scale", "0"],
            "--stiffness-scale must be a positive number, got 0",
        ),
        (
            vec!["--cohesion-exponent", "NaN"],
            "cohesion_exponent must be finite",
        ),
        (
            vec!["--target-deg", "40", "--converge-deg=-0.5"],
            "convergence threshold must be a finite angle >= 0, got -0.5°",
        ),
    ] {
        let cli = Cli::try_parse_from(
            ["x", "drum", "--class", "C"]
                .into_iter()
                .chain(args.iter().copied()),
        )
        .unwrap();
        let e = dem::cli::run(cli.args).unwrap_err().to_string();
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

#[test]
fn repose_heap_options_parse_and_refuse_bad_sizes_before_simulating() {
    let r = Cli::try_parse_from([
        "x",
        "repose",
        "--class",
        "C",
        "--heap",
        "large",
        "--base-mm",
        "300",
        "--rim-mm",
        "0",
        "--sliding-scale",
        "0.5,1.5",
    ])
    .unwrap();
    assert!(matches!(
        &r.args.command,
        DemCommand::Repose {
            heap: dem::cli::HeapSize::Large,
            base_mm: Some(b),
            rim_mm: Some(rim),
            model: dem::cli::ModelArgs {
                sliding_scale: Some(k),
                ..
            },
            ..
        } if *b == 300.0 && *rim == 0.0 && k[..] == [0.5, 1.5]
    ));
    // Each bad value is refused with the flag's name, before a heap is formed (these
    // return at once; a heap would take minutes).
    for (args, needle) in [
        (
            vec!["--base-mm=-3"],
            "--base-mm must be a positive number, got -3",
        ),
        (
            vec!["--slice-mm", "0"],
            "--slice-mm must be a positive number, got 0",
        ),
        (vec!["--rim-mm=-1"], "--rim-mm must be at least 0, got -1"),
        (vec!["--sliding-scale", "1,2,3"], "got 3 numbers"),
        (
            vec!["--sliding-scale=-1"],
            "--sliding-scale must be at least 0, got -1",
        ),
        (
            vec!["--stiffness-scale=-1"],
            "--stiffness-scale must be a positive number, got -1",
        ),
        (
            vec!["--cohesion-exponent", "inf"],
            "heap case: cohesion_exponent must be finite",
        ),
        // A base narrower than the column is the heap case's own check.
        (vec!["--base-mm", "20"], "column"),
        // A poured heap's stream must hold one pellet at any yaw (refused before a pellet
        // is released).
        (
            vec!["--method", "poured", "--column-mm", "10"],
            "pouring stream 10.0 mm narrower than one pellet cell",
        ),
    ] {
        let cli = Cli::try_parse_from(
            ["x", "repose", "--class", "C", "--heap", "large"]
                .into_iter()
                .chain(args.iter().copied()),
        )
        .unwrap();
        let e = dem::cli::run(cli.args).unwrap_err().to_string();
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

fn req(seed: u64) -> RatesRequest {
    RatesRequest {
        replicates: 2,
        seed,
        command: "test".into(),
        ..RatesRequest::new(
            &["A", "C"],
            &[28.0, 30.0],
            HopperCase::representative("A", 63.0, 28.0, seed),
        )
    }
}

/// A case's result as `rate_run::aggregate` reads it: `rate`, `clogged`, and samples every
/// 0.02 s over 0.3 s of a 1 kg bed that passes a tenth of itself, so that its steady window
/// (from 0.15 s, the representative case's 0.05 s stroke and 0.1 s) holds samples and the
/// rate counts as steady.
fn d(rate: f64, clogged: bool) -> Discharge {
    let samples = (0..=15)
        .map(|k| (k as f64 * 0.02, k as f64 * 0.02 / 3.0))
        .collect();
    Discharge {
        rate_kg_s: rate,
        slice_rate_kg_s: rate,
        flow_time_s: 1.0,
        flow_time_12kg_s: 1.0,
        clogged,
        mass_left_kg: 0.0,
        mass_total_kg: 1.0,
        samples,
        spheres: 1,
        steps: 1,
        dt: 1.0,
        wall_seconds: 0.0,
        stage_seconds: vec![],
        bed_top_mm: vec![],
        passed_by_x_g: vec![],
    }
}

#[test]
fn aggregation_gives_mean_sd_and_marks_clogging() {
    let r = req(1);
    assert_eq!(r.cases().len(), 8);
    assert_ne!(
        r.inputs_hash(),
        req(2).inputs_hash(),
        "seed not in the inputs hash"
    );
    assert_eq!(r.inputs_hash(), req(1).inputs_hash());
    let res = vec![
        d(0.5, false),
        d(0.7, false),
        d(0.6, false),
        d(0.6, false),
        d(0.0, true),
        d(0.0, true),
        d(0.4, false),
        d(0.0, true),
    ];
    let e = aggregate(&r, &res).unwrap();
    assert_eq!(e.len(), 4);
    assert!((e[0].rate_g_per_s - 600.0).abs() < 1e-9);
    assert!((e[0].sd_g_per_s - 100.0 * 2f64.sqrt()).abs() < 1e-6);
    assert_eq!(e[1].sd_g_per_s, 0.0);
    assert!(e[2].clogged && e[2].rate_g_per_s == 0.0);
    // One of two replicates clogged is not a majority: the flowing one gives the rate.
    assert!(!e[3].clogged && (e[3].rate_g_per_s - 400.0).abs() < 1e-9 && e[3].replicates == 1);
}

/// Puts a table of `entries` and its cases `res` in the table cache `dir` under the
/// inputs hash of `r`, as `rate_run::compute` leaves them.
fn cache_table(
    dir: &std::path::Path,
    r: &RatesRequest,
    entries: Vec<rates::RateEntry>,
    res: &[Discharge],
) {
    let table = rates::RateTable {
        provenance: rates::Provenance {
            source: "dem".into(),
            inputs_sha256: r.inputs_hash(),
            ..Default::default()
        },
        entries,
    };
    let h = r.inputs_hash();
    std::fs::write(dir.join(format!("rates-{h}.toml")), table.to_toml_string()).unwrap();
    std::fs::write(
        dir.join(format!("rates-{h}.cases.json")),
        serde_json::to_string(res).unwrap(),
    )
    .unwrap();
}

#[test]
fn cache_serves_a_table_by_inputs_hash() {
    let dir = tempfile::tempdir().unwrap();
    let r = req(1);
    let res = vec![d(0.5, false); 8];
    let entries = aggregate(&r, &res).unwrap();
    cache_table(dir.path(), &r, entries.clone(), &res);
    let (t, cases, cached) = dem::rate_run::compute(&r, Some(dir.path()), false).unwrap();
    assert!(cached.table && cached.cases == 8);
    assert_eq!(cases.len(), 8);
    assert_eq!(t.entries, entries);
    assert_eq!(t.provenance.command, "test");
    // A request with another seed has another hash: not served from this cache entry.
    let other = dir
        .path()
        .join(format!("rates-{}.toml", req(2).inputs_hash()));
    assert!(!other.exists());
}

#[test]
fn shipped_rate_table_is_engine_made_and_readable_by_the_plc_format() {
    let text = include_str!("../../config/rates-dem.toml");
    let t = rates::RateTable::from_toml_str(text, "config/rates-dem.toml").unwrap();
    assert_eq!(t.provenance.source, "dem");
    assert!(t.provenance.command.starts_with("feedstation dem rates "));
    assert_eq!(t.provenance.inputs_sha256.len(), 64);
    assert_eq!(t.classes(), ["A", "B", "C"]);
    assert_eq!(t.entries.len(), 15);
    for c in ["A", "B", "C"] {
        // A class that flows at some opening gives the PLC a curve; one that clogs at every
        // opening (class A of the current table, docs/dem.md) gives the PLC's clear refusal.
        let flows = t.entries.iter().any(|e| e.class == c && !e.clogged);
        match t.curve(c, 63.0) {
            Ok(_) => assert!(flows, "class {c}: a curve from clogged entries only"),
            Err(e) => {
                assert!(!flows, "class {c} flows but has no curve: {e}");
                assert!(matches!(e, rates::RateError::NoFlow { ref class, .. } if class == c));
            }
        }
    }
}

#[test]
fn case_choices_reach_every_case_and_the_provenance() {
    use dem::scenario::hopper::RodSpheres;
    let c = Cli::try_parse_from([
        "x",
        "rates",
        "--class",
        "A,C",
        "--baffle-mm",
        "28",
        "--out",
        "t.toml",
        "--stiffness-scale",
        "1",
        "--max-groove",
        "0.1",
        "--fill-g",
        "120",
        "--cohesive-friction",
        "net",
        "--rolling-load",
        "repulsive",
        "--rolling",
        "none",
        "--rolling-scale",
        "0.5",
        "--sliding-scale",
        "1.5,2",
        "--fill-orientation",
        "random",
        "--baffle-sliding-scale",
        "0",
        "--clump-contacts",
        "shared",
        "--end-walls",
        "--apron-mm",
        "40",
        "--gate-mm",
        "80",
        "--pellet-sizes",
        "mean",
        "--coulomb-limit",
        "spring",
    ])
    .unwrap();
    let DemCommand::Rates { case, .. } = c.args.command else {
        panic!("not rates")
    };
    let mut t = HopperCase::representative("A", 63.0, 28.0, 1);
    case.apply(&mut t).unwrap();
    assert_eq!(t.stiffness_scale, 1.0);
    assert_eq!(t.rod, RodSpheres::MaxGroove(0.1));
    assert!((t.fill_kg - 0.12).abs() < 1e-15);
    let flags = case.other_flags();
    assert_eq!(
        flags,
        " --stiffness-scale 1 --max-groove 0.1 --cohesive-friction net --rolling-load repulsive --rolling-scale 0.5 --sliding-scale 1.5,2 --baffle-sliding-scale 0 --clump-contacts shared --fill-orientation random --apron-mm 40 --gate-mm 80 --pellet-sizes mean --coulomb-limit spring --end-walls"
    );
    // Every choice reaches the case as it is serialized (its cache key and dump).
    let json = serde_json::to_string(&t).unwrap();
    assert_eq!(t.coulomb_limit, dem::contact::CoulombLimit::Spring);
    assert!(json.contains("\"coulomb_limit\":\"spring\""), "{json}");
    assert_eq!(t.sizes, dem::scenario::hopper::PelletSizes::Mean);
    assert!(json.contains("\"sizes\":\"mean\""), "{json}");
    assert!(t.end_walls);
    assert!((t.apron - 0.04).abs() < 1e-15);
    assert!(json.contains("\"apron\":0.04"), "{json}");
    assert!((t.gate - 0.08).abs() < 1e-15);
    assert!(json.contains("\"gate\":0.08"), "{json}");
    assert!(json.contains("\"end_walls\":true"), "{json}");
    assert_eq!(t.clump_contacts, dem::contact::ClumpContacts::Shared);
    assert!(json.contains("\"clump_contacts\":\"shared\""), "{json}");
    assert_eq!(t.baffle_sliding_scale, 0.0);
    assert_eq!(t.fill, dem::scenario::hopper::FillOrientation::Random);
    assert!(json.contains("\"fill\":\"random\""), "{json}");
    assert_eq!(t.rolling_load, dem::contact::RollingLoad::Repulsive);
    assert!(json.contains("\"rolling_load\":\"repulsive\""), "{json}");
    assert_eq!(t.rolling, dem::contact::RollingModel::None);
    assert_eq!(t.rolling_scale, 0.5);
    assert_eq!(t.sliding_scale, [1.5, 2.0]);
    // The groove rule resolves per class: A's rods get 11 spheres, C's keep six.
    let db = dem::material::MaterialDb::paper();
    assert_eq!(t.rod.for_class(db.class("A").unwrap()), 11);
    assert_eq!(t.rod.for_class(db.class("C").unwrap()), 6);
    // A choice changes the inputs hash; the defaults serialize as before (no new keys).
    let req = |template: HopperCase| RatesRequest {
        replicates: 1,
        ..RatesRequest::new(&["A"], &[28.0], template)
    };
    let base = HopperCase::representative("A", 63.0, 28.0, 1);
    assert_ne!(req(base.clone()).inputs_hash(), req(t).inputs_hash());
    // The seed's choices (six spheres, Thornton–Yin, layered fill, directional rolling)
    // add no keys, so tables computed before these options existed keep their hash; the
    // representative case's cdt rolling is a key, so it never meets those old entries.
    let legacy = HopperCase {
        rolling: dem::contact::RollingModel::Directional,
        ..base.clone()
    };
    let json = serde_json::to_string(&legacy).unwrap();
    for key in [
        "rod",
        "cohesive_friction",
        "rolling_load",
        "fill\"",
        "rolling",
        "rolling_scale",
        "sliding_scale",
        "rolling_arm",
        "baffle_sliding_scale",
        "clump_contacts",
        "end_walls",
        "apron",
        "gate",
    ] {
        assert!(!json.contains(key), "{key} in {json}");
    }
    let json = serde_json::to_string(&base).unwrap();
    assert!(json.contains("\"rolling\":\"Cdt\""), "{json}");
    let back: HopperCase = serde_json::from_str(&serde_json::to_string(&legacy).unwrap()).unwrap();
    assert_eq!(
        back, legacy,
        "an old key without `rolling` reads as directional"
    );
    assert!(
        serde_json::to_string(&HopperCase {
            rod: RodSpheres::MaxGroove(0.1),
            ..base.clone()
        })
        .unwrap()
        .contains("max-groove")
    );
    // Values no case can run with are refused with the flag's name.
    let bad = Cli::try_parse_from([
        "x",
        "discharge",
        "--class",
        "A",
        "--baffle-mm",
        "28",
        "--max-groove=-1",
    ])
    .unwrap();
    let e = dem::cli::run(bad.args).unwrap_err().to_string();
    assert!(e.contains("--max-groove"), "{e}");
    // --sliding-scale: one number scales both pairs, two scale them apart, three or a
    // negative one are refused.
    // A C 30 discharge with `extra` flags applied to the representative case.
    let discharge_case = |extra: &[&str]| {
        let mut v = vec!["x", "discharge", "--class", "C", "--baffle-mm", "30"];
        v.extend_from_slice(extra);
        let c = Cli::try_parse_from(v).unwrap();
        let DemCommand::Discharge { case, .. } = c.args.command else {
            panic!("not discharge")
        };
        let mut t = base.clone();
        case.apply(&mut t).map(|()| t)
    };
    let sliding = |v: &str| discharge_case(&[v]).map(|t| t.sliding_scale);
    assert_eq!(sliding("--sliding-scale=1.25").unwrap(), [1.25, 1.25]);
    assert_eq!(sliding("--sliding-scale=1,1.5").unwrap(), [1.0, 1.5]);
    for v in [
        "--sliding-scale=1,2,3",
        "--sliding-scale=-0.5",
        "--sliding-scale=1,NaN",
    ] {
        let e = sliding(v).unwrap_err().to_string();
        assert!(e.contains("--sliding-scale"), "{v}: {e}");
    }
    for v in ["--baffle-sliding-scale=-1", "--baffle-sliding-scale=NaN"] {
        let e = discharge_case(&[v]).unwrap_err().to_string();
        assert!(e.contains("--baffle-sliding-scale"), "{v}: {e}");
    }
    // --rolling-arm body is the directional form's option: it keys the case, and a case
    // with another rolling form refuses it when it is built.
    let arm = |extra: &[&str]| discharge_case(extra).unwrap();
    let body = arm(&["--rolling", "directional", "--rolling-arm", "body"]);
    assert_eq!(body.rolling_arm, dem::contact::RollingArm::Body);
    assert!(
        serde_json::to_string(&body)
            .unwrap()
            .contains("\"rolling_arm\":\"body\"")
    );
    let db = dem::material::MaterialDb::paper();
    let Err(e) = dem::scenario::hopper::build(&arm(&["--rolling-arm", "body"]), &db) else {
        panic!("body arm with cdt must be refused")
    };
    let e = e.to_string();
    assert!(e.contains("directional"), "{e}");
}

#[test]
fn a_clogged_case_survives_the_cache_round_trip() {
    // A clog has no finite 12 kg flow time; JSON writes the infinity as null, and the cache
    // must read it back (it did not: every cached table with a clog failed to load).
    let mut c = d(0.0, true);
    c.flow_time_12kg_s = f64::INFINITY;
    let json = serde_json::to_string(&vec![c.clone()]).unwrap();
    assert!(json.contains("\"flow_time_12kg_s\":null"), "{json}");
    let back: Vec<Discharge> = serde_json::from_str(&json).unwrap();
    assert_eq!(back[0].flow_time_12kg_s, f64::INFINITY);
    assert_eq!(back[0].clogged, c.clogged);
    let finite: Vec<Discharge> =
        serde_json::from_str(&serde_json::to_string(&vec![d(0.5, false)]).unwrap()).unwrap();
    assert_eq!(finite[0].flow_time_12kg_s, 1.0);
}

#[test]
fn a_table_is_assembled_from_the_case_cache_without_simulating() {
    use dem::rate_run::{CaseCache, case_hash};
    let dir = tempfile::tempdir().unwrap();
    let r = req(1);
    let cc = CaseCache::new(dir.path());
    // Distinct fake results: had any case been simulated instead, its rate would differ
    // from these (and the run would take minutes, not milliseconds).
    let fakes: Vec<Discharge> = (0..8).map(|k| d(0.4 + 0.01 * k as f64, false)).collect();
    for (c, f) in r.cases().iter().zip(&fakes) {
        assert!(cc.load(c).unwrap().is_none());
        cc.store(c, f).unwrap();
    }
    let (t, cases, used) = dem::rate_run::compute(&r, Some(dir.path()), false).unwrap();
    assert_eq!(
        used,
        dem::rate_run::CacheUse {
            table: false,
            cases: 8
        }
    );
    assert_eq!(cases, fakes);
    assert_eq!(t.entries, aggregate(&r, &fakes).unwrap());
    // ... and the assembled table is now in the table cache too.
    assert!(
        dir.path()
            .join(format!("rates-{}.toml", r.inputs_hash()))
            .exists()
    );
    // More replicates: the first two seeds of every entry are the same cases.
    let more = RatesRequest {
        replicates: 3,
        ..req(1)
    };
    let shared = more
        .cases()
        .iter()
        .filter(|c| r.cases().iter().any(|o| case_hash(o) == case_hash(c)))
        .count();
    assert_eq!(shared, 8);
    assert_ne!(more.inputs_hash(), r.inputs_hash());
    // Another choice (here the fill) is another case.
    let mut other = r.cases()[0].clone();
    other.fill_kg *= 2.0;
    assert!(cc.load(&other).unwrap().is_none());
}

#[test]
fn a_rod_rule_that_gives_six_spheres_shares_the_six_sphere_cases() {
    use dem::rate_run::case_hash;
    use dem::scenario::hopper::RodSpheres;
    let with = |class: &str, rod| HopperCase {
        rod,
        ..HopperCase::representative(class, 63.0, 30.0, 2)
    };
    // The groove rule leaves B and C at six spheres: same run, same key.
    for c in ["B", "C"] {
        assert_eq!(
            case_hash(&with(c, RodSpheres::MaxGroove(0.1))),
            case_hash(&with(c, RodSpheres::Fixed(6))),
            "class {c}"
        );
    }
    // A gets 11 spheres under it: another run, another key (and not the key of an explicit
    // 11-sphere rod either: only the six-sphere case is folded).
    let a = case_hash(&with("A", RodSpheres::MaxGroove(0.1)));
    assert_ne!(a, case_hash(&with("A", RodSpheres::Fixed(6))));
    assert_ne!(a, case_hash(&with("A", RodSpheres::Fixed(11))));
}

#[test]
fn a_damaged_case_cache_entry_is_an_error_that_names_the_file() {
    use dem::rate_run::CaseCache;
    let dir = tempfile::tempdir().unwrap();
    let r = req(1);
    let cc = CaseCache::new(dir.path());
    let c = &r.cases()[3];
    cc.store(c, &d(0.5, false)).unwrap();
    std::fs::write(cc.path(c), "{\"rate_kg_s\": 0.5, trunc").unwrap();
    let e = dem::rate_run::compute(&r, Some(dir.path()), false)
        .unwrap_err()
        .to_string();
    let name = cc
        .path(c)
        .file_name()
        .unwrap()
        .to_string_lossy()
        .to_string();
    assert!(e.contains(&name) && e.contains("delete it"), "{e}");
}

/// Runs the `dem` binary with `args` and `--cache-dir dir`, and asserts that it succeeded.
/// One representative case's discharge, as the tests below call it.
const C30_SEED4: [&str; 7] = [
    "discharge",
    "--class",
    "C",
    "--baffle-mm",
    "30",
    "--seed",
    "4",
];

fn dem_with_cache(args: &[&str], dir: &std::path::Path) -> std::process::Output {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .args(args)
        .arg("--cache-dir")
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn discharge_is_served_from_the_case_cache_it_shares_with_rates() {
    use dem::rate_run::CaseCache;
    let dir = tempfile::tempdir().unwrap();
    // The case `dem discharge --class C --baffle-mm 30 --seed 4` asks for.
    let c = HopperCase::representative("C", 63.0, 30.0, 4);
    let mut fake = d(0.123456, false);
    fake.spheres = 4242;
    CaseCache::new(dir.path()).store(&c, &fake).unwrap();
    let out = dem_with_cache(&C30_SEED4, dir.path());
    let got: Discharge = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got, fake);
    assert!(String::from_utf8_lossy(&out.stderr).contains("served from the case cache"));
}

/// `dem discharge ... | head`: the reader of the standard output is gone before the
/// result is printed (a case served from the cache prints at once). Before, the stand-alone
/// binary's `println!` panicked ("failed printing to stdout: Broken pipe", a backtrace under
/// RUST_BACKTRACE, status 101); now it ends quietly with 141, as `feedstation` does.
#[test]
fn a_reader_that_goes_away_ends_the_dem_binary_quietly() {
    use dem::rate_run::CaseCache;
    let dir = tempfile::tempdir().unwrap();
    let c = HopperCase::representative("C", 63.0, 30.0, 4);
    CaseCache::new(dir.path())
        .store(&c, &d(0.123456, false))
        .unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .args(C30_SEED4)
        .arg("--cache-dir")
        .arg(dir.path())
        .env("RUST_BACKTRACE", "1")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("served from the case cache"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(141), "{err}");
}

/// A dozen softened pellets (tests/stl.rs's case): a real discharge of a few seconds.
const DOZEN_PELLETS: [&str; 17] = [
    "discharge",
    "--class",
    "C",
    "--baffle-mm",
    "34",
    "--seed",
    "3",
    "--fill-g",
    "7.2",
    "--width-mm",
    "50",
    "--slice-mm",
    "40",
    "--stiffness-scale",
    "0.001",
    "--cohesion-exponent",
    "0.4",
];

#[test]
fn discharge_reports_progress_on_stderr_and_refuses_a_bad_interval() {
    let tiny: Vec<&str> = DOZEN_PELLETS
        .into_iter()
        .chain(["--max-flow-s", "0.16", "--no-cache"])
        .collect();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .args(&tiny)
        .args(["--progress-s", "0.05"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let got: Discharge = serde_json::from_slice(&out.stdout).unwrap();
    // The JSON names the case the flags made: the slice, fill, opening and seed asked for,
    // and the defaults of what was not asked.
    let js: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let case: HopperCase = serde_json::from_value(js["case"].clone()).unwrap();
    let want = HopperCase::representative("C", 63.0, 34.0, 3);
    assert_eq!(
        (case.class.as_str(), case.baffle_mm, case.seed, case.slice),
        ("C", 34.0, 3, 0.04)
    );
    assert!((case.fill_kg - 0.0072).abs() < 1e-12, "{}", case.fill_kg);
    assert_eq!(
        (case.gate, case.end_walls, case.max_flow_time),
        (0.0, false, 0.16)
    );
    assert_eq!(case.dt_fraction, want.dt_fraction);
    // A 0.16 s window ends before the steady window (0.15 s on) can hold its three samples:
    // the rate is the mean over the whole flow, and the JSON and a note on stderr say so.
    assert_eq!(js["rate_basis"], "mean_over_flow", "{js}");
    assert!(
        err.contains("note: rate_kg_s is the mean over the whole flow")
            && err.contains("--max-flow-s of at least 0.21 s"),
        "{err}"
    );
    let mut lines: Vec<&str> = err.lines().filter(|l| l.starts_with("t ")).collect();
    // The opening first, with the bed's mass, then one report at the first sample at or
    // past each 0.05 s mark of the 0.16 s run.
    assert_eq!(lines.len(), 4, "{err}");
    let open = lines.remove(0);
    let bed = format!(
        "the baffle opens on a settled bed of {:.0} g",
        got.mass_total_kg * 1e3
    );
    assert!(
        open.starts_with("t 0.00 s: ") && open.contains(&bed),
        "{err}"
    );
    let total = format!("of {:.0} g through", got.mass_total_kg * 1e3);
    assert!(lines.iter().all(|l| l.contains(&total)), "{err}");
    // Each line's time and mass are those of a sample of the run's JSON.
    for l in &lines {
        let t: f64 = l[2..l.find(" s:").unwrap()].parse().unwrap();
        let g: f64 = l[l.find(": ").unwrap() + 2..l.find(" of").unwrap()]
            .parse()
            .unwrap();
        let s = got
            .samples
            .iter()
            .find(|s| (s.0 - t).abs() < 0.005)
            .unwrap();
        assert_eq!(g, (s.1 * 1e3).round(), "{l} vs sample {s:?}");
    }
    // A negative or non-finite interval is refused with the flag's name.
    for bad in ["--progress-s=-1", "--progress-s=NaN"] {
        let c = Cli::try_parse_from(["x"].into_iter().chain(tiny.iter().copied()).chain([bad]))
            .unwrap();
        let e = dem::cli::run(c.args).unwrap_err().to_string();
        assert!(e.contains("--progress-s"), "{e}");
    }
}

/// The default case cache follows the XDG base directories: `$XDG_CACHE_HOME/feedstation-dem`,
/// else `$HOME/.cache/feedstation-dem`, and with neither it is an error asking for
/// `--cache-dir`. It used to be `./target/dem-cache` of whatever directory the binary ran in
/// (with `CARGO_TARGET_DIR` unset, as for an installed binary): `/etc/feedstation/target/`.
#[test]
fn the_default_case_cache_is_the_users_cache_directory_never_the_working_directory() {
    let cwd = tempfile::tempdir().unwrap();
    let home = tempfile::tempdir().unwrap();
    let xdg = tempfile::tempdir().unwrap();
    let tiny: Vec<&str> = DOZEN_PELLETS
        .into_iter()
        .chain(["--max-flow-s", "0.05", "--progress-s", "0"])
        .collect();
    let run = |vars: &[(&str, &std::path::Path)]| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_dem"));
        cmd.args(&tiny)
            .current_dir(cwd.path())
            .env_remove("XDG_CACHE_HOME")
            .env_remove("HOME")
            .env_remove("CARGO_TARGET_DIR");
        for (k, v) in vars {
            cmd.env(k, v);
        }
        let out = cmd.output().unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let cases = |dir: &std::path::Path| files_under(&dir.join("feedstation-dem/cases")).len();
    // HOME only: computed and stored under ~/.cache, then served from there.
    let (ok, err) = run(&[("HOME", home.path())]);
    assert!(ok && !err.contains("served from the case cache"), "{err}");
    assert_eq!(cases(&home.path().join(".cache")), 1);
    let (ok, err) = run(&[("HOME", home.path())]);
    assert!(ok && err.contains("served from the case cache"), "{err}");
    // XDG_CACHE_HOME comes first: a cache of its own, computed there.
    let (ok, err) = run(&[("HOME", home.path()), ("XDG_CACHE_HOME", xdg.path())]);
    assert!(ok && !err.contains("served from the case cache"), "{err}");
    assert_eq!(cases(xdg.path()), 1);
    // Neither: refused, naming what to give.
    let (ok, err) = run(&[]);
    assert!(!ok && err.contains("--cache-dir"), "{err}");
    // Nothing at all in the working directory.
    let left: Vec<_> = std::fs::read_dir(cwd.path()).unwrap().flatten().collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Without `XDG_CACHE_HOME`, `HOME` and `--cache-dir`, `rates` stops before any case runs
/// with an error of its own naming both variables and what to do. It used to be a
/// `DemError::Config` and read "invalid configuration: no cache directory: ...", though
/// nothing was wrong with the request.
#[test]
fn rates_without_a_cache_directory_says_what_to_set_before_any_case_runs() {
    let cwd = tempfile::tempdir().unwrap();
    let table = cwd.path().join("t.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .arg("rates")
        .args(&DOZEN_PELLETS[1..])
        .args(["--threads", "1", "--out"])
        .arg(&table)
        .current_dir(cwd.path())
        .env_remove("XDG_CACHE_HOME")
        .env_remove("HOME")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert_eq!(
        err.trim_end(),
        "error: no cache directory for the DEM's results: neither XDG_CACHE_HOME nor HOME is \
         set to an absolute path; set one of them (the cache is then \
         $XDG_CACHE_HOME/feedstation-dem or $HOME/.cache/feedstation-dem), or give \
         --cache-dir DIR (rates, discharge and drum also run without a cache with --no-cache)"
    );
    // Refused before a case ran: nothing was written, in the working directory or at --out.
    let left: Vec<_> = std::fs::read_dir(cwd.path()).unwrap().flatten().collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn discharge_writes_particle_frames_and_the_same_json() {
    // With and without frames: the frames only read.
    let tiny: Vec<&str> = DOZEN_PELLETS
        .into_iter()
        .chain(["--max-flow-s", "0.1", "--progress-s", "0"])
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    let run = |extra: &[&std::ffi::OsStr]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
            .args(&tiny)
            .args(extra)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{err}");
        (
            serde_json::from_slice::<Discharge>(&out.stdout).unwrap(),
            err,
        )
    };
    let (plain, _) = run(&["--no-cache".as_ref()]);
    let (framed, err) = run(&[
        "--dump-dir".as_ref(),
        frames.as_os_str(),
        "--dump-every-s".as_ref(),
        "0.04".as_ref(),
    ]);
    assert_eq!(
        (framed.samples.clone(), framed.steps, framed.mass_left_kg),
        (plain.samples.clone(), plain.steps, plain.mass_left_kg)
    );
    // A frame every 0.04 s from the opening to the last sample (0.1 s and the sample that
    // reaches it), each at the sample nearest its time, each one `dump custom` frame.
    let half = 0.5 * plain.samples[1].0;
    let t_last = plain.samples.last().unwrap().0;
    let want = (0..)
        .take_while(|k| 0.04 * *k as f64 <= t_last + half)
        .count();
    assert!(want >= 3, "{t_last}");
    let mut names: Vec<String> = std::fs::read_dir(&frames)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), want, "{names:?}");
    assert!(err.contains(&format!("{want} frames in")), "{err}");
    let last = std::fs::read_to_string(frames.join(names.last().unwrap())).unwrap();
    let spheres = dem::scenario::liggghts::parse_dump(&last).unwrap();
    assert!(!spheres.is_empty() && spheres.len() <= plain.spheres);
    // Frames are the case's own run: the interval needs them asked for.
    let c = Cli::try_parse_from(
        ["x"]
            .into_iter()
            .chain(tiny.iter().copied())
            .chain(["--dump-every-s", "1"]),
    );
    let Err(e) = c else {
        panic!("--dump-every-s without --dump-dir was taken")
    };
    let e = e.to_string();
    assert!(e.contains("--dump-dir"), "{e}");
}

#[test]
fn drum_is_served_from_the_case_cache() {
    use dem::rate_run::CaseCache;
    use dem::scenario::drum::{self, Drum, DrumCase};
    let dir = tempfile::tempdir().unwrap();
    // The case `dem drum --class C --surface-energy 0.3 --seed 4 --rpm 5 ...` asks for, a
    // small soft drum of 16 pellets sampled briefly: should its key ever differ from the one
    // the command looks up, the command computes it (25 s in debug beside other work) and the
    // test fails on the cache message instead of running a full drum.
    let mut case = DrumCase::standard("C", 0.3, 4).unwrap();
    case.rpm = 5.0;
    case.radius = 35.0 * 1e-3;
    case.slice = 34.0 * 1e-3;
    case.fill = 0.1;
    case.spin_up_turns = 0.0;
    case.measure_turns = 0.01;
    case.model.stiffness_scale = 0.002;
    let fake = Drum {
        angle_deg: 41.234567,
        angle_sd_deg: 2.5,
        angle_min_deg: 35.0,
        angle_max_deg: 47.0,
        angle_p10_deg: 38.0,
        angle_p90_deg: 44.5,
        avalanches: 3,
        avalanche_angle_deg: Some(45.0),
        rest_angle_deg: None,
        r2_mean: 0.97,
        com_deg: 40.0,
        pellets: 4242,
        samples: vec![],
        profile: vec![(0.0, 0.05)],
        sim_time: 8.0,
        wall_s: 600.0,
    };
    let cache = CaseCache::new(dir.path());
    cache
        .store_entry(&cache.entry(&drum::cache_key(&case)), &fake)
        .unwrap();
    let out = dem_with_cache(
        &[
            "drum",
            "--class",
            "C",
            "--surface-energy",
            "0.3",
            "--seed",
            "4",
            "--rpm",
            "5",
            "--radius-mm",
            "35",
            "--slice-mm",
            "34",
            "--fill",
            "0.1",
            "--spin-up-turns",
            "0",
            "--measure-turns",
            "0.01",
            "--stiffness-scale",
            "0.002",
        ],
        dir.path(),
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("served from the case cache"));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got["angle_deg"], 41.234567);
    assert_eq!(got["pellets"], 4242);
    assert_eq!(got["case"]["rpm"], 5.0);
    assert_eq!(got["case"]["surface_energy"], 0.3);
}

#[test]
fn discharge_exports_a_liggghts_case_whose_every_deck_variable_it_defines() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("c30");
    let run = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
            .args(C30_SEED4)
            .args(["--fill-orientation", "random"])
            .args(extra)
            .arg("--export-liggghts")
            .arg(&out_dir)
            .output()
            .unwrap()
    };
    // The paper's γ cannot go to LIGGGHTS-PUBLIC: refused, nothing written, nothing run.
    let out = run(&[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--surface-energy 0"), "{err}");
    assert!(!out_dir.exists());
    let out = run(&["--surface-energy", "0"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["pellets"], 904);
    assert_eq!(summary["spheres_per_pellet"], 6);
    assert_eq!(summary["insert_seed"], 1_000_039);
    let case_in = std::fs::read_to_string(out_dir.join("case.in")).unwrap();
    let defined: std::collections::HashSet<&str> = case_in
        .lines()
        .filter_map(|l| l.strip_prefix("variable "))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    // Every ${name} of the repository's deck is the export's, or the deck's own.
    let deck = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/liggghts/in.hopper"),
    )
    .unwrap();
    let own: std::collections::HashSet<&str> = deck
        .lines()
        .filter_map(|l| l.strip_prefix("variable "))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    let used: Vec<&str> = deck
        .split("${")
        .skip(1)
        .map(|s| &s[..s.find('}').unwrap()])
        .collect();
    assert!(used.len() > 30, "{used:?}");
    for v in used {
        assert!(
            defined.contains(v) || own.contains(v),
            "in.hopper uses ${{{v}}}, which case.in does not define"
        );
    }
    // The deck reads the files the export wrote, and writes the settled bed the engine
    // can start from.
    for f in ["case.in", "rod.txt", "bin.stl", "baffle.stl"] {
        assert!(deck.contains(f), "{f}");
        assert!(out_dir.join(f).exists(), "{f}");
    }
    assert!(deck.contains("write_dump all custom settled.dump id type x y z radius"));
    // A bed to start from is the engine's, not the deck's; a missing one is named.
    let refused = |extra: &[&std::ffi::OsStr]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
            .args(C30_SEED4)
            .args(extra)
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let os = |s: &'static str| std::ffi::OsStr::new(s);
    let bed = dir.path().join("settled.dump");
    std::fs::write(&bed, "not read by the export").unwrap();
    let other = dir.path().join("other");
    let err = refused(&[
        os("--surface-energy"),
        os("0"),
        os("--start-bed"),
        bed.as_os_str(),
        os("--export-liggghts"),
        other.as_os_str(),
    ]);
    assert!(
        err.contains("--start-bed") && err.contains("insert/pack"),
        "{err}"
    );
    assert!(!other.exists());
    let missing = dir.path().join("missing.dump");
    let err = refused(&[os("--start-bed"), missing.as_os_str()]);
    assert!(
        err.contains("missing.dump") && err.contains("cannot read"),
        "{err}"
    );
    // A file that is no dump: refused with the reason before anything runs.
    let err = refused(&[os("--start-bed"), bed.as_os_str(), os("--no-cache")]);
    assert!(
        err.contains("settled bed") && err.contains("ITEM: ATOMS"),
        "{err}"
    );
}

#[test]
fn rates_without_a_terminal_log_a_line_per_case() {
    // Under nohup, a service or a pipe the bar cannot be drawn; the table must still say
    // on stderr which case finished and what came of it (stderr here is a pipe).
    let dir = tempfile::tempdir().unwrap();
    // In a directory that does not exist yet: made when the table is written.
    let out_file = dir.path().join("new/sub/t.toml");
    // The steady pellets (class C, 28 mm, seed 3): a table of two replicates, seeds 3 and 4.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .arg("rates")
        .args(steady_pellets())
        .args(["--replicates", "2", "--max-flow-s", "0.3"])
        .args(["--threads", "1", "--no-cache", "--out"])
        .arg(&out_file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    for (k, seed) in [(1, 3), (2, 4)] {
        let head = format!("[{k}/2] C 28 mm seed {seed}: ");
        let line = err
            .lines()
            .find(|l| l.starts_with(&head))
            .unwrap_or_else(|| panic!("no {head:?} line in {err}"));
        assert!(
            line.ends_with(" s)") && (line.contains("kg/s") || line.contains("clogged")),
            "{line}"
        );
    }
    assert!(out_file.is_file());
}

/// Runs `dem rates` on the dozen pellets' case (class C, 34 mm, seed 3) with `extra` flags
/// and no terminal; (success, stderr). Its 7 g bed drains before the steady window at any
/// flow window (80 % of it has passed by 0.18 s, the window starts at 0.15 s): a table of it
/// that runs is refused (`rates_refuses_an_entry_whose_bed_drained_before_the_steady_window`).
fn dozen_rates(extra: &[&std::ffi::OsStr]) -> (bool, String) {
    rates_on(&DOZEN_PELLETS[1..], extra)
}

/// The dozen pellets' flags after `discharge` with the values of the flags in `set`
/// replaced.
fn dozen_with(set: &[(&str, &'static str)]) -> Vec<&'static str> {
    let mut v = DOZEN_PELLETS[1..].to_vec();
    for (flag, value) in set {
        let at = v.iter().position(|f| f == flag).unwrap();
        v[at + 1] = value;
    }
    v
}

/// The dozen pellets' case with 12 g at 28 mm: a bed that lasts past the steady window
/// (seeds 3 and 4: four samples in it, 80 % passed by 0.24 s; about 5 s each, debug), so a
/// table of it is written.
fn steady_pellets() -> Vec<&'static str> {
    dozen_with(&[("--fill-g", "12"), ("--baffle-mm", "28")])
}

/// Runs `dem rates` with the case flags `case` and `extra` flags, one thread and no
/// terminal; (success, stderr).
fn rates_on(case: &[&str], extra: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .arg("rates")
        .args(case)
        .args(["--threads", "1"])
        .args(extra)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn rates_refuses_a_bad_request_cache_or_output_before_any_case_runs() {
    // Each of these used to be found only after cases had run (an unknown class failed
    // alone while the others were simulated; a duplicate opening was refused by the
    // table's validation at the end; an unwritable cache or --out after every case had been
    // computed), or never (a slope of 0 spun in the fill for ever). Without a terminal each
    // finished case prints a "[k/n]" line: none may appear.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("afile");
    std::fs::write(&file, "").unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("t.toml");
    let os = |s: &'static str| std::ffi::OsStr::new(s);
    let good_cache = [os("--cache-dir"), cache.as_os_str()];
    let good_out = [os("--out"), out.as_os_str()];
    let bad_cache = file.join("cache");
    // The reviewer's: a cache that reads as empty (so the old code ran every case) but
    // cannot be created.
    let proc_cache = std::path::Path::new("/proc/nonexistent-dem-cache");
    let bad_out = file.join("t.toml");
    let cases: Vec<(Vec<&std::ffi::OsStr>, String)> = vec![
        (
            vec![os("--cache-dir"), proc_cache.as_os_str()],
            format!("{}: cannot write", proc_cache.display()),
        ),
        (
            vec![os("--class"), os("Z,C")],
            "unknown pellet class `Z`".into(),
        ),
        (
            vec![os("--baffle-mm"), os("34,34")],
            "34 mm is given twice".into(),
        ),
        (vec![os("--slope-deg"), os("0")], "--slope-deg".into()),
        (vec![os("--slope-deg"), os("NaN")], "got NaN".into()),
        (vec![os("--slope-deg=-5")], "got -5".into()),
        (vec![os("--slope-deg"), os("95")], "got 95".into()),
        (vec![os("--replicates"), os("0")], "--replicates".into()),
        // The reviewer's window, and one just short of the 0.21 s the 0.05 s stroke needs.
        (
            vec![os("--max-flow-s"), os("0.1")],
            "--max-flow-s 0.1 s is too short for a steady rate".into(),
        ),
        (
            vec![os("--max-flow-s"), os("0.2")],
            "give --max-flow-s 0.21 or more for the 0.05 s stroke".into(),
        ),
        (
            vec![os("--cache-dir"), bad_cache.as_os_str()],
            format!("{}: cannot write", bad_cache.display()),
        ),
        (
            vec![os("--out"), bad_out.as_os_str()],
            format!("{}: cannot write", file.display()),
        ),
        (
            vec![os("--out"), dir.path().as_os_str()],
            "is a directory".into(),
        ),
    ];
    for (flags, want) in cases {
        // With the good cache and output unless the case gives its own (a --class or
        // --baffle-mm given here adds to the dozen pellets' C and 34).
        let mut args: Vec<&std::ffi::OsStr> = Vec::new();
        if !flags.contains(&os("--cache-dir")) {
            args.extend(good_cache);
        }
        if !flags.contains(&os("--out")) {
            args.extend(good_out);
        }
        args.extend(&flags);
        let t0 = std::time::Instant::now();
        let (ok, err) = dozen_rates(&args);
        assert!(!ok && err.contains(&want), "{flags:?}: {err}");
        assert!(!err.contains("[1/"), "{flags:?} ran a case: {err}");
        assert!(t0.elapsed().as_secs() < 20, "{flags:?}: {:?}", t0.elapsed());
    }
    assert!(!out.exists());
    assert!(
        std::fs::read_dir(cache.join("cases"))
            .map(|d| d.count())
            .unwrap_or(0)
            == 0,
        "a refused table stored a case"
    );
    // An --out in a directory that does not exist yet: a run refused after the output's
    // check (here for its cache) leaves no directory behind (the check used to make it).
    let new_out = dir.path().join("new/sub/t.toml");
    let (ok, err) = dozen_rates(&[
        os("--cache-dir"),
        bad_cache.as_os_str(),
        os("--out"),
        new_out.as_os_str(),
    ]);
    assert!(!ok && err.contains("cannot write"), "{err}");
    assert!(!dir.path().join("new").exists());
}

#[test]
fn discharge_refuses_a_bin_slope_the_bin_cannot_have() {
    // The reviewer's probe: a slope of 0 hung with no output (an infinitely high floor),
    // NaN reported "a settled bed of -0 g", negative and >90° ran.
    for slope in ["0", "NaN", "-20", "90", "120", "inf", "2"] {
        for fill in ["layered", "random"] {
            let c = Cli::try_parse_from([
                "x",
                "discharge",
                "--class",
                "A",
                "--baffle-mm",
                "28",
                "--fill-g",
                "1",
                "--max-flow-s",
                "0.05",
                "--no-cache",
                "--threads",
                "1",
                "--fill-orientation",
                fill,
                &format!("--slope-deg={slope}"),
            ])
            .unwrap();
            let e = dem::cli::run(c.args).unwrap_err().to_string();
            assert!(
                e.contains("--slope-deg") && e.contains(&format!("got {slope}")),
                "{slope} {fill}: {e}"
            );
        }
    }
}

#[test]
fn rates_and_discharge_refuse_a_baffle_opening_the_bin_cannot_have() {
    // The reviewer's probe: `--baffle-mm 500` was accepted by both, in a bin whose long wall
    // (the gate's height) is 327.4 mm at 63°: the plate lifted past the wall's top, a wide-open
    // gate's rate named "500 mm". The range is (0, L], L = 250 mm · cot θ + 200 mm.
    use dem::scenario::hopper;
    let at = |slope: f64| {
        let mut c = HopperCase::representative("C", slope, 30.0, 4);
        c.baffle_mm = hopper::baffle_range_mm(&c).unwrap().1;
        c
    };
    let l63 = at(63.0).baffle_mm;
    assert!((l63 - 327.38).abs() < 0.01, "{l63}");
    assert!((at(80.0).baffle_mm - 244.08).abs() < 0.01);
    // Just inside (the wall's height itself) builds, the representative case and the
    // dozen pellets' bin alike.
    hopper::preflight(&[at(63.0), at(80.0)]).unwrap();
    // `rates`: refused before any case runs (the dozen pellets' 34 mm and these).
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("t.toml");
    let os = std::ffi::OsStr::new;
    for (flags, got) in [
        (vec!["--baffle-mm", "500"], "got 500"),
        (vec!["--baffle-mm", "327.5"], "got 327.5"),
        (vec!["--baffle-mm", "300", "--slope-deg", "80"], "got 300"),
        (vec!["--baffle-mm=0"], "got 0"),
        (vec!["--baffle-mm=-2"], "got -2"),
        (vec!["--baffle-mm", "NaN"], "got NaN"),
        (vec!["--baffle-mm", "inf"], "got inf"),
    ] {
        let mut args = vec![os("--cache-dir"), cache.as_os_str(), os("--out")];
        args.push(out.as_os_str());
        args.extend(flags.iter().copied().map(os));
        let t0 = std::time::Instant::now();
        let (ok, err) = dozen_rates(&args);
        assert!(
            !ok && err.contains("--baffle-mm") && err.contains(got) && err.contains("at most"),
            "{flags:?}: {err}"
        );
        assert!(!err.contains("[1/"), "{flags:?} ran a case: {err}");
        assert!(t0.elapsed().as_secs() < 20, "{flags:?}: {:?}", t0.elapsed());
    }
    assert!(!out.exists());
    assert!(files_under(&cache).is_empty(), "{:?}", files_under(&cache));
    let e = dozen_rates(&[
        os("--cache-dir"),
        cache.as_os_str(),
        os("--out"),
        out.as_os_str(),
        os("--baffle-mm"),
        os("500"),
    ])
    .1;
    assert!(
        e.contains("above 0 mm and at most 327.38 mm at --slope-deg 63, got 500"),
        "{e}"
    );
    // `discharge`: the same refusal, and the slope's own first when both are bad.
    for (baffle, slope, want) in [
        ("500", "63", "--baffle-mm"),
        ("244.1", "80", "--baffle-mm"),
        ("0", "63", "--baffle-mm"),
        ("NaN", "63", "--baffle-mm"),
        ("500", "0", "--slope-deg"),
    ] {
        let c = Cli::try_parse_from([
            "x",
            "discharge",
            "--class",
            "C",
            "--fill-g",
            "1",
            "--no-cache",
            &format!("--baffle-mm={baffle}"),
            &format!("--slope-deg={slope}"),
        ])
        .unwrap();
        let e = dem::cli::run(c.args).unwrap_err().to_string();
        assert!(
            e.contains(want)
                && e.contains(&format!(
                    "got {}",
                    if want == "--baffle-mm" { baffle } else { slope }
                )),
            "{baffle} {slope}: {e}"
        );
    }
    // The limit is shown rounded down, so that a value shown as allowed is: at 47° the wall
    // is 433.1288 mm, and 433.13 is refused as above "at most 433.12" (it said 433.13).
    let c = Cli::try_parse_from([
        "x",
        "discharge",
        "--class",
        "C",
        "--no-cache",
        "--baffle-mm=433.13",
        "--slope-deg=47",
    ])
    .unwrap();
    let e = dem::cli::run(c.args).unwrap_err().to_string();
    assert!(
        e.contains("at most 433.12 mm at --slope-deg 47, got 433.13"),
        "{e}"
    );
    // Accepted (the export runs no case): the wall's height, and an opening lower than a
    // pellet (a gate that clogs).
    for (baffle, slope) in [
        ("327.38", "63"),
        ("244.08", "80"),
        ("433.12", "47"),
        ("1", "63"),
    ] {
        let to = dir.path().join(format!("export-{baffle}"));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
            .args(["discharge", "--class", "C", "--surface-energy", "0"])
            .args(["--baffle-mm", baffle, "--slope-deg", slope])
            .arg("--export-liggghts")
            .arg(&to)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{baffle} {slope}: {err}");
        assert!(to.join("case.in").exists());
    }
}

#[test]
fn a_bed_that_passes_nothing_has_a_rate_of_plus_zero() {
    // A bed that passed nothing in the timed steps printed `"discharge_rate_kg_s":-0.0`
    // (the negated slope of a flat mass line), in `dem bench`'s JSON and text alike.
    use dem::scenario::wedge::{BenchResult, second_half_rate};
    let flat = [(0.0, 2.5), (0.1, 2.5), (0.2, 2.5), (0.3, 2.5)];
    let rate = second_half_rate(&flat);
    assert!(rate == 0.0 && rate.is_sign_positive(), "{rate}");
    let r = BenchResult {
        spheres: 400,
        steps: 0,
        threads: 1,
        sphere_steps_per_s: 0.0,
        discharge_rate_kg_s: rate,
        sphere_steps: 0,
        seconds: 0.0,
        state_digest: "0123456789abcdef".into(),
    };
    let json = serde_json::to_string(&r).unwrap();
    assert!(!json.contains("-0"), "{json}");
    assert!(!format!("{:.4}", r.discharge_rate_kg_s).starts_with('-'));
    // A bed that passes pellets keeps its rate: 2 kg lost over the second half's 1 s.
    let falling = [(0.0, 5.0), (1.0, 4.0), (2.0, 3.0), (3.0, 1.0)];
    assert!((second_half_rate(&falling) - 2.0).abs() < 1e-12);
}

#[test]
fn aggregation_refuses_an_entry_that_neither_flowed_nor_clogged() {
    // A case that passed nothing in its window without meeting the clog rule (here a
    // 0.3 s window: no 0.3 s stall after the 0.05 s stroke fits in it) used to make a zero
    // rate not marked clogged, which the table's validation refused with no word of which
    // case.
    let r = req(5);
    let mut none = d(0.0, false);
    none.mass_left_kg = 0.4;
    none.mass_total_kg = 0.4;
    none.samples = (0..=15).map(|k| (k as f64 * 0.02, 0.0)).collect();
    // A 28 (seeds 5, 6), A 30, C 28, C 30: C 30 passes nothing in both seeds.
    let mut res = vec![d(0.5, false); 6];
    res.extend([none.clone(), none.clone()]);
    let e = aggregate(&r, &res).unwrap_err();
    assert!(
        matches!(&e, dem::DemError::NoRate { class, baffle_mm, .. } if class == "C" && *baffle_mm == 30.0),
        "{e:?}"
    );
    let e = e.to_string();
    for want in [
        "class C at 30 mm",
        "seed 5 passed 0.0 of 400.0 g in its 0.30 s flow window",
        "seed 6 passed",
        "0 of 2 replicate(s) clogged",
        "--max-flow-s",
    ] {
        assert!(e.contains(want), "{want:?} in {e}");
    }
    // One seed clogged and one that passed nothing: not a clog by the majority, no rate.
    res[6] = d(0.0, true);
    let e = aggregate(&r, &res).unwrap_err().to_string();
    assert!(
        e.contains("1 of 2 replicate(s) clogged") && !e.contains("seed 5"),
        "{e}"
    );
    // Both clogged: a clogged entry, as before; a flowing seed beside one that passed
    // nothing: the flowing one's rate.
    res[7] = d(0.0, true);
    assert!(aggregate(&r, &res).unwrap()[3].clogged);
    res[6] = d(0.3, false);
    res[7] = none;
    let e = aggregate(&r, &res).unwrap();
    assert!(!e[3].clogged && (e[3].rate_g_per_s - 150.0).abs() < 1e-9);
    // Results that are not one per case are refused, not sliced past their end.
    assert!(aggregate(&r, &res[..7]).is_err());
}

/// A flowing case whose 1 kg bed has drained by 0.12 s (80 % passed by 0.10 s), before the
/// steady window from 0.15 s opens: its rate is the mean over the whole flow.
fn drained() -> Discharge {
    use dem::scenario::hopper;
    let samples = vec![
        (0.0, 0.0),
        (0.02, 0.1),
        (0.04, 0.3),
        (0.06, 0.5),
        (0.08, 0.7),
        (0.10, 0.85),
        (0.12, 0.97),
    ];
    let rate = hopper::steady_rate(&samples, 0.05, 1.0);
    assert!(!hopper::rate_is_steady(&samples, 0.05, 1.0));
    Discharge {
        samples,
        mass_left_kg: 0.03,
        ..d(rate, false)
    }
}

#[test]
fn aggregation_refuses_an_entry_whose_replicates_drained_before_the_steady_window() {
    // A bed too small for its opening drained before the steady window: its rate (the mean
    // over the whole flow, opening stroke included) used to be written as the entry's steady
    // rate, unmarked. Every such entry is named, each with its seed and when its bed had
    // drained, and the error says what to change.
    let r = req(5);
    // A 28 (seeds 5, 6), A 30, C 28, C 30.
    let mut res = vec![d(0.5, false); 8];
    res[1] = drained();
    res[6] = drained();
    res[7] = drained();
    let e = aggregate(&r, &res).unwrap_err();
    assert!(matches!(e, dem::DemError::NoSteadyRate { .. }), "{e:?}");
    let e = e.to_string();
    for want in [
        "class A at 28 mm, seed 6: 80 % of its 1000.0 g had passed by 0.1 s",
        "steady window from 0.15 s held 0 of the 3 samples",
        "class C at 30 mm, seed 5",
        "class C at 30 mm, seed 6",
        "raise --fill-g, now 540 g",
        "stay in the case cache",
    ] {
        assert!(e.contains(want), "{want:?} in {e}");
    }
    // The steady entries are not named.
    assert!(!e.contains("A at 30") && !e.contains("C at 28"), "{e}");
    // A clogged entry (most replicates clogged) keeps no rate of its flowing replicate: a
    // clog, written as before; with all its cases steady the table is made.
    res[1] = d(0.5, false);
    res[6] = d(0.0, true);
    let t = aggregate(&r, &res).unwrap_err().to_string();
    assert!(
        t.contains("class C at 30 mm, seed 6") && !t.contains("seed 5"),
        "{t}"
    );
    res[7] = d(0.0, true);
    let t = aggregate(&r, &res).unwrap();
    assert!(t[3].clogged);
    // A drained replicate beside a steady one is refused too: the mean of the two would be
    // half a steady rate.
    res[7] = drained();
    res[6] = d(0.5, false);
    assert!(aggregate(&r, &res).is_err());
}

#[test]
fn a_cached_table_whose_entry_is_no_steady_rate_is_not_served() {
    // A table an earlier version computed and cached with a drained case is refused when
    // served from the table cache, as when computed.
    let dir = tempfile::tempdir().unwrap();
    let r = req(1);
    let mut res = vec![d(0.5, false); 8];
    res[2] = drained();
    // The table as the earlier version wrote it: the drained case's rate as A 30's.
    let mut entries = aggregate(&r, &vec![d(0.5, false); 8]).unwrap();
    entries[1].rate_g_per_s = (0.5 + res[2].rate_kg_s) / 2.0 * 1e3;
    cache_table(dir.path(), &r, entries, &res);
    let e = dem::rate_run::compute(&r, Some(dir.path()), false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no steady rate for class A at 30 mm, seed 1"),
        "{e}"
    );
}

#[test]
fn rates_refuses_an_entry_whose_bed_drained_before_the_steady_window() {
    // The dozen pellets' 7 g at 34 mm with the default 1.5 s window (options the request's
    // check takes): the bed has drained by about 0.2 s, before the steady window (from
    // 0.15 s) holds three samples. The table used to be written with the mean over the
    // whole flow as the entry's rate; now it is refused naming the case, and the case
    // stays in the case cache.
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("t.toml");
    let os = std::ffi::OsStr::new;
    let (ok, err) = dozen_rates(&[
        os("--cache-dir"),
        cache.as_os_str(),
        os("--out"),
        out.as_os_str(),
    ]);
    assert!(!ok, "{err}");
    assert!(
        err.contains("[1/1] C 34 mm seed 3: "),
        "it ran its case: {err}"
    );
    for want in [
        "no steady rate for class C at 34 mm, seed 3: 80 % of its 7.0 g had passed by",
        "steady window from 0.15 s held",
        "raise --fill-g, now 7.2 g",
    ] {
        assert!(err.contains(want), "{want:?} in {err}");
    }
    assert!(!out.exists());
    assert_eq!(files_under(&cache.join("cases")).len(), 1);
    // ... and the same again, its case served from the case cache, is refused the same.
    let (ok, again) = dozen_rates(&[
        os("--cache-dir"),
        cache.as_os_str(),
        os("--out"),
        out.as_os_str(),
    ]);
    assert!(
        !ok && again.contains("no steady rate for class C at 34 mm"),
        "{again}"
    );
    assert!(!again.contains("[1/1]"), "it ran its case again: {again}");
    assert!(!out.exists());
}

#[test]
fn a_table_whose_entry_neither_flowed_nor_clogged_names_it_and_keeps_its_cases() {
    // The dozen pellets at a 2 mm opening (a third of a pellet's diameter) in the shortest
    // window a table takes, 0.21 s: nothing reaches the zone, and no stall fits (it needs
    // 0.3 s after the 0.05 s stroke). The table is refused with the case named, and the
    // computed case stays in the case cache (the table is not written, nor its table-cache
    // entry). (Until session 53 a 0.01 s window, which the request's check now refuses.)
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("t.toml");
    let os = std::ffi::OsStr::new;
    let (ok, err) = rates_on(
        &dozen_with(&[("--baffle-mm", "2")]),
        &[
            os("--max-flow-s"),
            os("0.21"),
            os("--cache-dir"),
            cache.as_os_str(),
            os("--out"),
            out.as_os_str(),
        ],
    );
    assert!(!ok, "{err}");
    assert!(
        err.contains("class C at 2 mm") && err.contains("seed 3 passed 0.0 of"),
        "{err}"
    );
    assert!(
        !err.contains("zero rate on an entry not marked clogged"),
        "{err}"
    );
    assert!(!out.exists());
    let stored: Vec<_> = std::fs::read_dir(cache.join("cases"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        stored.len() == 1 && stored[0].starts_with("case-") && stored[0].ends_with(".json"),
        "{stored:?}"
    );
    let tables = std::fs::read_dir(&cache)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("rates-")
        })
        .count();
    assert_eq!(tables, 0);
}

// What `rates` and `discharge` refuse before any case runs because its world cannot be built
// (here a fill the bin cannot hold): the case named by class, opening and seed with the
// build's error, and nothing computed or written: no table, no case in the cache, no frame
// directory.

/// [`DOZEN_PELLETS`]'s case (class C, 34 mm, seed 3) without its subcommand, with 20 kg in
/// its 40 mm slice of a 50 mm bin, far more than its lattice holds.
fn overfilled() -> Vec<&'static str> {
    let mut args = DOZEN_PELLETS[1..].to_vec();
    let fill = args.iter().position(|&a| a == "--fill-g").unwrap() + 1;
    args[fill] = "20000";
    args
}

/// Runs the `dem` binary with `args` and no terminal; (success, stderr).
fn dem(args: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Files under `dir`, recursively.
fn files_under(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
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

const NAMED: &str = "the case class C at 34 mm, seed 3 cannot be built";
const CAUSE: &str = "does not fit above the bin";

#[test]
fn rates_refuses_a_table_whose_case_cannot_be_built_before_any_case_runs() {
    // The case used to be found only when it was built in its turn, its "[k/n] ... failed"
    // line printed among the others' while they ran on.
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("t.toml");
    let os = std::ffi::OsStr::new;
    let mut args = vec![os("rates")];
    args.extend(overfilled().into_iter().map(os));
    args.extend([
        os("--replicates"),
        os("2"),
        os("--threads"),
        os("1"),
        os("--cache-dir"),
        cache.as_os_str(),
        os("--out"),
        out.as_os_str(),
    ]);
    let t0 = std::time::Instant::now();
    let (ok, err) = dem(&args);
    assert!(!ok && err.contains(NAMED) && err.contains(CAUSE), "{err}");
    assert!(!err.contains("[1/"), "a case ran: {err}");
    assert!(t0.elapsed().as_secs() < 20, "{:?}", t0.elapsed());
    assert!(!out.exists());
    assert!(files_under(&cache).is_empty(), "{:?}", files_under(&cache));
}

#[test]
fn discharge_refuses_a_case_that_cannot_be_built_before_its_frame_directory_is_made() {
    // `discharge --dump-dir` used to make the directory first and then fail in the build.
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let frames = dir.path().join("frames");
    let os = std::ffi::OsStr::new;
    for extra in [
        vec![os("--dump-dir"), frames.as_os_str()],
        vec![os("--cache-dir"), cache.as_os_str()],
    ] {
        let mut args = vec![os("discharge")];
        args.extend(overfilled().into_iter().map(os));
        args.extend(extra);
        let (ok, err) = dem(&args);
        assert!(!ok && err.contains(NAMED) && err.contains(CAUSE), "{err}");
        assert!(!frames.exists(), "the frame directory was made");
        assert!(files_under(&cache).is_empty(), "{:?}", files_under(&cache));
    }
}

#[test]
fn contact_damping_and_spring_capped_flags_reach_the_case_and_its_hash_only_when_set() {
    // The opt-in models of the review of revision 2: each reaches the case as serialized
    // (so its cache key and the table's inputs hash), the flags text and the provenance; the
    // defaults add no key, so revision 2's hashes (the shipped table's) are unchanged.
    let c = Cli::try_parse_from([
        "x",
        "rates",
        "--class",
        "B",
        "--baffle-mm",
        "28",
        "--out",
        "t.toml",
        "--contact-damping",
        "effective",
        "--coulomb-limit",
        "spring-capped",
        "--damping-tension",
        "clamp",
    ])
    .unwrap();
    let DemCommand::Rates { case, .. } = c.args.command else {
        panic!("not rates")
    };
    let base = HopperCase::representative("B", 63.0, 28.0, 1);
    let mut t = base.clone();
    case.apply(&mut t).unwrap();
    assert_eq!(t.contact_damping, dem::contact::ContactDamping::Effective);
    assert_eq!(t.coulomb_limit, dem::contact::CoulombLimit::SpringCapped);
    assert_eq!(
        case.other_flags(),
        " --coulomb-limit spring-capped --contact-damping effective --damping-tension clamp"
    );
    assert_eq!(t.damping_tension, dem::contact::DampingTension::Clamp);
    let json = serde_json::to_string(&t).unwrap();
    assert!(json.contains("\"contact_damping\":\"effective\""), "{json}");
    assert!(
        json.contains("\"coulomb_limit\":\"spring-capped\""),
        "{json}"
    );
    assert!(json.contains("\"damping_tension\":\"clamp\""), "{json}");
    let plain = serde_json::to_string(&base).unwrap();
    assert!(
        !plain.contains("contact_damping")
            && !plain.contains("coulomb_limit")
            && !plain.contains("damping_tension"),
        "{plain}"
    );
    let req = |template: HopperCase| RatesRequest {
        replicates: 1,
        ..RatesRequest::new(&["B"], &[28.0], template)
    };
    let text = dem::rate_run::provenance_case(&req(t.clone()), 100);
    assert!(
        text.contains("effective mass")
            && text.contains("spring capped")
            && text.contains("clamped at 0"),
        "{text}"
    );
    assert_ne!(req(base.clone()).inputs_hash(), req(t).inputs_hash());
}

/// `repose` refuses a heap it cannot form or an angle no heap has, before any run: zero
/// pellets gave `"angle_deg": 0.0` as if a heap had been measured, and `--target-deg 95`
/// started a calibration toward the impossible.
#[test]
fn repose_refuses_an_empty_heap_and_an_angle_outside_0_to_90() {
    let parse = |extra: &[&str]| {
        let mut argv = vec!["x", "repose", "--class", "A"];
        argv.extend_from_slice(extra);
        Cli::try_parse_from(argv)
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    let e = parse(&["--pellets", "0"]).unwrap_err();
    assert!(e.contains("at least 2 pellets"), "{e}");
    for bad in ["95", "90", "0", "-5", "NaN"] {
        let e = parse(&[&format!("--target-deg={bad}")]).unwrap_err();
        assert!(
            e.contains("between 0 and 90 degrees") || e.contains("invalid"),
            "{bad}: {e}"
        );
    }
    assert!(parse(&["--pellets", "400", "--target-deg", "32.5"]).is_ok());
}

#[test]
fn a_table_cache_entry_cut_short_is_rebuilt_from_the_case_cache_not_an_error() {
    // The table cache's two files were written in place: a run killed (or out of disk)
    // while it wrote the cases' JSON left the TOML whole and the JSON half, and every later
    // run of the same table failed on it ("EOF while parsing"), though the case cache held
    // every case.
    use dem::rate_run::{CacheUse, CaseCache, compute};
    let dir = tempfile::tempdir().unwrap();
    let r = req(1);
    let cc = CaseCache::new(dir.path());
    let fakes: Vec<Discharge> = (0..8).map(|k| d(0.4 + 0.01 * k as f64, false)).collect();
    for (c, f) in r.cases().iter().zip(&fakes) {
        cc.store(c, f).unwrap();
    }
    let (t, _, _) = compute(&r, Some(dir.path()), false).unwrap();
    let h = r.inputs_hash();
    let toml = dir.path().join(format!("rates-{h}.toml"));
    let json = dir.path().join(format!("rates-{h}.cases.json"));
    for f in [&json, &toml] {
        let whole = std::fs::read(f).unwrap();
        std::fs::write(f, &whole[..whole.len() / 2]).unwrap();
        let (again, cases, used) = compute(&r, Some(dir.path()), false)
            .unwrap_or_else(|e| panic!("{} cut short: {e}", f.display()));
        assert_eq!(
            used,
            CacheUse {
                table: false,
                cases: 8
            }
        );
        assert_eq!((again.entries, cases), (t.entries.clone(), fakes.clone()));
        // ... and the entry is whole again, served as a table next time.
        assert_eq!(std::fs::read(f).unwrap(), whole);
        assert!(compute(&r, Some(dir.path()), false).unwrap().2.table);
    }
    // A table that reads but holds fewer entries than the request (a TOML cut at an entry's
    // end) is not served either.
    let text = std::fs::read_to_string(&toml).unwrap();
    let last = text.rfind("[[entry]]").unwrap();
    std::fs::write(&toml, &text[..last]).unwrap();
    let (again, _, used) = compute(&r, Some(dir.path()), false).unwrap();
    assert!(!used.table && again.entries.len() == 4, "{used:?}");
}

#[test]
fn rates_leaves_the_previous_table_whole_when_it_cannot_write_the_new_one() {
    // `--out` was written in place: a write that failed part-way (here the file-size limit,
    // as a full disk does) left the researcher's previous table cut off at the limit.
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("t.toml");
    let flags = [
        std::ffi::OsStr::new("--cache-dir"),
        cache.as_os_str(),
        std::ffi::OsStr::new("--out"),
        out.as_os_str(),
    ];
    let (ok, err) = rates_on(&steady_pellets(), &flags);
    assert!(ok, "{err}");
    let before = std::fs::read(&out).unwrap();
    assert!(before.len() > 1024, "{} bytes", before.len());
    // The same table again (served from the table cache, which writes nothing), with files
    // limited to 512 bytes and SIGXFSZ ignored, so that the write fails with EFBIG.
    let run = std::process::Command::new("sh")
        .arg("-c")
        .arg("trap '' XFSZ; ulimit -f 1; exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_dem"))
        .arg("rates")
        .args(steady_pellets())
        .args(["--threads", "1"])
        .args(flags)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{err}");
    assert!(
        err.contains("t.toml") && err.contains("cannot write"),
        "{err}"
    );
    let after = std::fs::read(&out).unwrap();
    assert!(
        after == before,
        "{} of the table's {} bytes left: {err}",
        after.len(),
        before.len()
    );
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(left.len(), 2, "a temporary file left behind: {left:?}");
}

#[test]
fn a_non_finite_cohesion_exponent_is_refused_by_rates_and_discharge() {
    // `repose` and `drum` refuse it (PelletModel::check); the hopper took it: with the
    // softened pellets' stiffness 0.001, `inf` made γ · 0.001^inf = 0 (no cohesion) and
    // NaN a NaN surface energy, run for the whole window and written into the provenance.
    for bad in ["inf", "NaN", "-inf"] {
        let flag = format!("--cohesion-exponent={bad}");
        let args: Vec<&str> = DOZEN_PELLETS[..15]
            .iter()
            .copied()
            .chain([flag.as_str(), "--no-cache", "--progress-s", "0"])
            .collect();
        let cli = Cli::try_parse_from(std::iter::once("x").chain(args.iter().copied())).unwrap();
        let t0 = std::time::Instant::now();
        let e = dem::cli::run(cli.args)
            .map(|()| "ran".to_string())
            .unwrap_or_else(|e| e.to_string());
        assert!(e.contains("--cohesion-exponent"), "{bad}: {e}");
        assert!(t0.elapsed().as_secs() < 5, "{bad}: {:?}", t0.elapsed());
        let mut template = HopperCase::dozen_pellets(1);
        template.cohesion_exponent = bad.parse().unwrap();
        let req = RatesRequest {
            replicates: 1,
            ..RatesRequest::new(&["C"], &[34.0], template)
        };
        let e = req.check().unwrap_err().to_string();
        assert!(e.contains("--cohesion-exponent"), "{bad}: {e}");
    }
}

#[test]
fn a_wedge_settle_cache_cut_short_is_settled_again_not_an_error() {
    // The settled wedge's snapshot was written in place: a `dem bench` killed (or out of
    // disk) while it wrote the snapshot left half a JSON file, and every later bench of
    // that case failed on it ("EOF while parsing").
    use dem::scenario::wedge::WedgeCase;
    let wc = WedgeCase {
        spheres: 400,
        height: 0.08,
        settle_steps: 200,
        ..Default::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let (fresh, _) = wc.bench(1, 20, Some(dir.path())).unwrap();
    let snap = dir.path().join(format!("wedge-{}.json", wc.key()));
    let whole = std::fs::read(&snap).unwrap();
    std::fs::write(&snap, &whole[..whole.len() / 2]).unwrap();
    let (again, _) = wc
        .bench(1, 20, Some(dir.path()))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(again.state_digest, fresh.state_digest);
    assert_eq!(
        std::fs::read(&snap).unwrap(),
        whole,
        "the snapshot not rewritten"
    );
}

#[test]
fn a_table_written_through_a_symbolic_link_keeps_the_link() {
    // Written whole by renaming a temporary file into place: renamed over a link, the new
    // table would have replaced the link and left its target (the table the station reads)
    // as it was.
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("rates-v1.toml");
    let link = dir.path().join("rates.toml");
    std::fs::write(&target, "old").unwrap();
    std::os::unix::fs::symlink(&target, &link).unwrap();
    dem::rate_run::write_atomic(&link, b"new").unwrap();
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert_eq!(std::fs::read(&target).unwrap(), b"new");
    // A path that does not exist yet is created as it is.
    let fresh = dir.path().join("fresh.toml");
    dem::rate_run::write_atomic(&fresh, b"x").unwrap();
    assert_eq!(std::fs::read(&fresh).unwrap(), b"x");
}

/// A table rewritten in place keeps its permissions (written whole by renaming a new file
/// into place, it took the new file's: a table made readable to the station's group only,
/// or kept from others, came out with the writer's umask), and a link to a table not
/// written yet (a dangling link, made ahead) is written through as a link to one that is.
#[test]
fn a_rewritten_table_keeps_its_mode_and_a_dangling_link_is_written_through() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("rates.toml");
    std::fs::write(&table, "old").unwrap();
    std::fs::set_permissions(&table, std::fs::Permissions::from_mode(0o640)).unwrap();
    dem::rate_run::write_atomic(&table, b"new").unwrap();
    assert_eq!(std::fs::read(&table).unwrap(), b"new");
    let mode = std::fs::metadata(&table).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o640, "mode {mode:o}");
    let link = dir.path().join("current.toml");
    std::os::unix::fs::symlink("rates-v2.toml", &link).unwrap();
    dem::rate_run::write_atomic(&link, b"v2").unwrap();
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink(),
        "the link was replaced by a file"
    );
    assert_eq!(
        std::fs::read(dir.path().join("rates-v2.toml")).unwrap(),
        b"v2"
    );
}
