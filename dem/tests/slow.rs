//! Slow checks (minutes each in release): run with
//! `cargo test -p dem --release --test slow -- --ignored --test-threads=1`.
//! Figures and outcomes are recorded in docs/validation.md (section "DEM engine").
//!
//! Hopper cases go through the per-case cache that `dem rates` and `dem discharge` fill
//! (`dem::rate_run::default_cache_dir()`: `$XDG_CACHE_HOME/feedstation-dem`, else
//! `$HOME/.cache/feedstation-dem`; before session 52 `$CARGO_TARGET_DIR/dem-cache`): a case a
//! rate table has computed is not computed again (results are bit-identical for any thread
//! count, so a cached case is the case). The drum test's drums go through the same cache,
//! which `dem drum` fills. Set `XDG_CACHE_HOME` to an empty directory to recompute
//! everything.

use dem::DemError;
use dem::scenario::hopper::{self, HopperCase};
use dem::scenario::repose::{self, HeapCase, Reading};
use dem::scenario::slot::{self, SlotCase};

/// Paper Table 3 (discharge_63deg.csv): (class, baffle, kg/s, clogged).
const PAPER: [(&str, f64, f64, bool); 9] = [
    ("A", 26.0, 0.5443, false),
    ("A", 28.0, 0.6253, false),
    ("A", 30.0, 0.7851, false),
    ("B", 26.0, 0.5273, false),
    ("B", 28.0, 0.6191, false),
    ("B", 30.0, 0.7723, false),
    ("C", 28.0, 0.0, true),
    ("C", 30.0, 0.5729, false),
    ("C", 32.0, 0.7219, false),
];

/// The default case cache directory (the tests need `XDG_CACHE_HOME` or `HOME`).
fn cache_dir() -> std::path::PathBuf {
    dem::rate_run::default_cache_dir().expect("the slow tests' case cache")
}

/// One hopper case on 2 threads, from the case cache when a table or an earlier run has
/// computed it (stored there otherwise).
fn run(case: &HopperCase) -> hopper::Discharge {
    dem::rate_run::CaseCache::new(&cache_dir())
        .load_or_run(case, 2)
        .unwrap()
        .0
}

fn mean_rate(class: &str, baffle: f64, reps: u64) -> (f64, f64, usize) {
    let mut v = Vec::new();
    let mut clogged = 0;
    for s in 1..=reps {
        let d = run(&HopperCase::representative(class, 63.0, baffle, s));
        if d.clogged {
            clogged += 1;
        } else {
            v.push(d.rate_kg_s);
        }
    }
    // As the rate table aggregates (rate_run::aggregate): over the flowing seeds.
    if v.is_empty() {
        return (0.0, 0.0, clogged);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let sd =
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() as f64 - 1.0).max(1.0)).sqrt();
    (m, sd, clogged)
}

/// Mean of seeds 1..=3 of one case family, the three rates, and how many of them clogged.
fn three_seeds(f: &dyn Fn(u64) -> HopperCase) -> (f64, Vec<f64>, usize) {
    let runs: Vec<_> = (1..=3).map(|s| run(&f(s))).collect();
    let rates: Vec<f64> = runs.iter().map(|d| d.rate_kg_s).collect();
    let clogged = runs.iter().filter(|d| d.clogged).count();
    (rates.iter().sum::<f64>() / 3.0, rates, clogged)
}

/// Stated error of the representative case: 20 % of the rate. The acceptance band is the
/// band the rate table has to meet against the paper (10 %) plus the replicate scatter of a
/// three-seed mean of this case (about 10 %). A clogged and a flowing entry (majority of
/// the three seeds) are never within the error: a clog is a different outcome, not a
/// small rate.
fn within_stated_error(name: &str, r: (f64, usize), r0: (f64, usize)) -> Result<(), String> {
    let (rate, clog) = r;
    let (rate0, clog0) = r0;
    let same_outcome = (2 * clog > 3) == (2 * clog0 > 3);
    let close = (rate == 0.0 && rate0 == 0.0) || (rate0 > 0.0 && (rate / rate0 - 1.0).abs() < 0.2);
    if same_outcome && close {
        Ok(())
    } else {
        Err(format!(
            "{name}: {rate:.4} kg/s ({clog}/3 clogged) vs {rate0:.4} kg/s ({clog0}/3 clogged)"
        ))
    }
}

#[test]
#[ignore = "slow: 12 hopper discharges of class C at the paper's stiffness, about an hour in release on 2 cores (57 minutes beside other work, with the 3 base cases cached)"]
fn representative_case_choices_do_not_move_the_rate_beyond_its_error() {
    // Each variant undoes one choice of the representative case, on class C at 30 mm and
    // 63° (the paper's optimum for C): bed mass and bin width, slice thickness (both
    // doubled) and the time step (10 % of the Rayleigh step instead of 20 %). The stiffness
    // is the paper's in all (the stiffness ladder below shows why). Class C because it is
    // the class whose rate these choices can be measured on at a cost a session can pay
    // (a 240 mm slice of A is about 8 times a C case), and because the fourth choice, the
    // rod's sphere count, does not apply to it: the seed's six spheres over C's L = 2.5 d
    // leave grooves 4.7 % of the sphere radius deep (A: 50 %; A's rod choice is the
    // rod_resolution test's, and docs/dem.md shows it moves A's outcome).
    // docs/validation.md records the outcome.
    let base = |s: u64| HopperCase::representative("C", 63.0, 30.0, s);
    let (r0, v0, c0) = three_seeds(&base);
    eprintln!("representative: {r0:.4} kg/s {v0:.3?}, {c0}/3 clogged");
    let deeper = |s: u64| HopperCase {
        fill_kg: 2.0 * base(s).fill_kg,
        trunc_width: 0.15,
        ..base(s)
    };
    let thicker = |s: u64| HopperCase {
        slice: 2.0 * base(s).slice,
        fill_kg: 2.0 * base(s).fill_kg,
        ..base(s)
    };
    let shorter_step = |s: u64| HopperCase {
        dt_fraction: 0.1,
        ..base(s)
    };
    let variants: [(&str, &dyn Fn(u64) -> HopperCase); 3] = [
        ("deeper", &deeper),
        ("thicker", &thicker),
        ("half time step", &shorter_step),
    ];
    let mut failures = Vec::new();
    for (name, f) in variants {
        let (r, v, c) = three_seeds(f);
        eprintln!("{name}: {r:.4} kg/s {v:.3?}, {c}/3 clogged");
        if let Err(e) = within_stated_error(name, (r, c), (r0, c0)) {
            failures.push(e);
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
#[ignore = "slow: 6 hopper discharges of class C at the paper's stiffness, 3 of them the whole 500 mm trough (about 20 minutes of case compute in release: 66-84 s per 120 mm case, 302-353 s per 500 mm case on one thread; docs/validation.md)"]
fn periodic_slice_stands_for_the_walled_trough() {
    // The paper's bin is a 500 mm box: the slot runs between two steel end walls, which a
    // periodic slice leaves out. Against the representative case (120 mm, periodic): the
    // whole 500 mm trough between end walls with a bed of the same depth (540 g per 120 mm
    // is 2.25 kg), class C at 30 mm, three seeds each, within the stated error (20 %) and
    // with the same outcome. (A walled 120 mm slice is not the check: its two walls weigh
    // four times what they do in the trough.) docs/validation.md records the outcome.
    let base = |s: u64| HopperCase::representative("C", 63.0, 30.0, s);
    let trough = |s: u64| HopperCase {
        slice: hopper::TROUGH_LENGTH,
        fill_kg: 2.25,
        end_walls: true,
        ..base(s)
    };
    let depth = |c: &HopperCase| c.fill_kg / c.slice;
    assert!((depth(&trough(1)) / depth(&base(1)) - 1.0).abs() < 1e-12);
    let (r0, v0, c0) = three_seeds(&base);
    eprintln!("periodic 120 mm: {r0:.4} kg/s {v0:.3?}, {c0}/3 clogged");
    let (r, v, c) = three_seeds(&trough);
    eprintln!("walled 500 mm: {r:.4} kg/s {v:.3?}, {c}/3 clogged");
    within_stated_error("walled 500 mm trough", (r, c), (r0, c0)).unwrap();
}

/// The cheapest case that shows the stiffness and shape effects (class A, 28 mm, 120 g in
/// an 80 mm bin, 40 mm slice, 0.8 s window: the representative case of the first table;
/// the ladders were run on it, so it keeps the 40 mm slice), at shear
/// moduli × `k`, surface energy scaled by k^`exponent` (or replaced by `gamma`), with the
/// 11-sphere rods for class A (grooves ≤ 10 % of r, as these ladders were run) unless `rod`
/// is given.
fn cheap(
    s: u64,
    k: f64,
    exponent: f64,
    gamma: Option<f64>,
    rod: Option<dem::scenario::hopper::RodSpheres>,
) -> HopperCase {
    let base = HopperCase::representative("A", 63.0, 28.0, s);
    HopperCase {
        slice: 0.04,
        fill_kg: 0.12,
        trunc_width: 0.08,
        max_flow_time: 0.8,
        stiffness_scale: k,
        cohesion_exponent: exponent,
        surface_energy: gamma,
        rod: rod.unwrap_or(dem::scenario::hopper::RodSpheres::MaxGroove(0.1)),
        ..base
    }
}

#[test]
#[ignore = "slow: 18 hopper discharges of the cheap case, about 50 minutes in release on 2 cores"]
fn stiffness_ladder_converges_to_the_paper_stiffness() {
    // Shear moduli × s for s = 0.02 and 0.1 against s = 1 (the paper's modulus), 11-sphere
    // rods, with the surface energy scaled by s^(2/5)
    // (Washino et al. 2018), kept (s^0: the pull-off force 3πγR* is kept), and with
    // cohesion off. A reduced stiffness is usable when its rate is within the stated error
    // (20 %, as above) of s = 1 with the same cohesion.
    let (rc, vc, cc) = three_seeds(&|s| cheap(s, 1.0, 0.4, None, None));
    eprintln!("cohesive, s = 1: {rc:.4} kg/s {vc:.3?}, {cc}/3 clogged");
    let (rn, vn, cn) = three_seeds(&|s| cheap(s, 1.0, 0.0, Some(0.0), None));
    eprintln!("no cohesion, s = 1: {rn:.4} kg/s {vn:.3?}, {cn}/3 clogged");
    let mut failures = Vec::new();
    for (label, k, exponent, gamma, reference) in [
        ("gamma x s^0.4", 0.02, 0.4, None, (rc, cc)),
        ("gamma x s^0.4", 0.1, 0.4, None, (rc, cc)),
        ("gamma kept", 0.1, 0.0, None, (rc, cc)),
        ("no cohesion", 0.1, 0.0, Some(0.0), (rn, cn)),
    ] {
        let (r, v, c) = three_seeds(&|s| cheap(s, k, exponent, gamma, None));
        eprintln!("{label}, s = {k}: {r:.4} kg/s {v:.3?}, {c}/3 clogged");
        let name = format!("{label}, s = {k}");
        if let Err(e) = within_stated_error(&name, (r, c), reference) {
            failures.push(e);
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
#[ignore = "slow: 9 hopper discharges of the cheap case at the paper's stiffness, about 60 minutes in release on 2 cores"]
fn rod_resolution_converges_at_the_paper_stiffness() {
    // The seed's six spheres leave class A's rod grooves of half the sphere radius, 11 leave
    // 10 % and 16 leave 4 %. The representative case (six) must give the rate of the
    // smoother rods within the stated error, with the same outcome; 11 against 16 is the
    // convergence of the smoother rods themselves.
    use dem::scenario::hopper::RodSpheres;
    let run = |n: usize| three_seeds(&|s| cheap(s, 1.0, 0.0, None, Some(RodSpheres::Fixed(n))));
    let (r16, v16, c16) = run(16);
    eprintln!("16 spheres: {r16:.4} kg/s {v16:.3?}, {c16}/3 clogged");
    let (r11, v11, c11) = run(11);
    eprintln!("11 spheres: {r11:.4} kg/s {v11:.3?}, {c11}/3 clogged");
    let (r6, v6, c6) = run(6);
    eprintln!("6 spheres: {r6:.4} kg/s {v6:.3?}, {c6}/3 clogged");
    let failures: Vec<String> = [
        within_stated_error("6 vs 16 spheres", (r6, c6), (r16, c16)),
        within_stated_error("11 vs 16 spheres", (r11, c11), (r16, c16)),
    ]
    .into_iter()
    .filter_map(Result::err)
    .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
#[ignore = "slow: 27 hopper discharges of the representative case at the paper's stiffness, 14,296 s of case compute in release (about 2 hours on 2 cores; docs/validation.md)"]
fn paper_63deg_rates_within_10_percent_and_clogging() {
    let mut failures = Vec::new();
    let mut by_class: std::collections::BTreeMap<&str, Vec<(f64, f64)>> = Default::default();
    for (class, baffle, paper, clog) in PAPER {
        let (m, sd, clogged) = mean_rate(class, baffle, 3);
        eprintln!(
            "{class} {baffle} mm: {m:.4} ± {sd:.4} kg/s (paper {paper}), clogged {clogged}/3"
        );
        if clog {
            if clogged < 2 {
                failures.push(format!("{class} {baffle} mm should clog, {clogged}/3 did"));
            }
            continue;
        }
        if clogged >= 2 {
            failures.push(format!("{class} {baffle} mm clogged, paper flows"));
        }
        if (m / paper - 1.0).abs() > 0.10 {
            failures.push(format!(
                "{class} {baffle} mm: {m:.4} vs paper {paper} ({:+.0} %)",
                (m / paper - 1.0) * 100.0
            ));
        }
        by_class.entry(class).or_default().push((baffle, m));
    }
    for (c, v) in &by_class {
        if v.windows(2).any(|w| w[1].1 <= w[0].1) {
            failures.push(format!(
                "class {c}: rate does not increase with baffle height: {v:?}"
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
#[ignore = "slow: 4 slot discharges, about 5 minutes in release"]
fn slot_orifice_follows_beverloo_with_published_k_and_c() {
    // Beverloo's k is 1.0..3.0 in the literature (1.4 to 1.5 typical for spheres); the
    // slot-law coefficient is about 1.0 (2-D form of Beverloo's correlation); we accept
    // 0.7..1.4 since our estimate of the bulk density carries ~10 % uncertainty.
    let flows: Vec<_> = [5.0, 6.0, 8.0, 10.0]
        .iter()
        .map(|n| slot::run(&SlotCase::new(n * 3.2e-3), 2).unwrap())
        .collect();
    for f in &flows {
        eprintln!(
            "slot {:.1} mm: {:.4} kg/s, bulk density {:.0}",
            f.slot * 1e3,
            f.rate_kg_s,
            f.bulk_density
        );
    }
    let (k, c) = slot::fit_beverloo(&flows, 3.2e-3, 0.02);
    eprintln!("Beverloo fit: k = {k:.2}, C = {c:.2}");
    assert!((1.0..=3.0).contains(&k), "k = {k}");
    assert!((0.7..=1.4).contains(&c), "C = {c}");
}

#[test]
#[ignore = "slow: 10 to 22 large fixed-base heaps of 2317 class-C pellets at the paper's stiffness, two at a time on two threads, 5 to 8 minutes each in release (docs/validation.md)"]
fn repose_calibration_recovers_a_known_surface_energy() {
    // Self-consistency (the paper prints no measured angle): "the angle" at a γ is the mean
    // of the large class-C heap's angle (`HeapCase::large`: base 15 pellet lengths, the
    // paper's stiffness; the paper calibrates on class C) over seeds 1 and 2, and the target
    // is that angle at γ = 0.11 J/m² (the paper's 0.22 for C, read with the pull-off
    // 3/2 π γ R* of its package's manual, is our 0.11: docs/validation.md). The curve
    // `CURVE_G` gives the γ band whose angles are within 5 % of the target; regula falsi
    // from the seed's [0, 0.5] (its ends are the curve's heaps), run until a reading is
    // within the two-seed mean's standard error of the target, must return a γ whose angle
    // is within 5 % and which lies in that band. The angle identifies γ only if every γ up
    // to the target forms a heap that shed its excess (above it, both seeds may be steeper
    // than the heap measures: the calibration bisects towards such an end), the two seeds
    // agree within the 5 % band at every measured γ (else the 5 % is below the heap's own
    // noise) and the band is one resolved interval strictly inside the bracket (neither
    // γ = 0 nor γ = 0.5 within 5 %) and inside [γ/2, 2γ] of the known γ.
    use std::collections::BTreeMap;
    use std::sync::Mutex;
    const TARGET_G: f64 = 0.11;
    const CURVE_G: [f64; 5] = [0.0, 0.055, TARGET_G, 0.22, 0.5];
    let memo: Mutex<BTreeMap<(u64, u64), Result<Reading, String>>> = Mutex::new(BTreeMap::new());
    let heap = |g: f64, seed: u64| -> Result<Reading, String> {
        let key = (g.to_bits(), seed);
        if let Some(r) = memo.lock().unwrap().get(&key) {
            return r.clone();
        }
        let r = repose::run(&HeapCase::large("C", g, seed).unwrap(), 1).inspect(|h| {
            eprintln!(
                "γ = {g:.3} seed {seed}: {:.2}° (left {:.2}° R² {:.3}, right {:.2}° R² {:.3}; \
                 cone {:.2}°; {:.1} mm high, {} pellets on the base{}; {:.2} s simulated, \
                 {:.0} s wall)",
                h.angle_deg,
                h.left.angle_deg,
                h.left.r2,
                h.right.angle_deg,
                h.right.r2,
                h.cone_angle_deg,
                h.height * 1e3,
                h.pellets_on_base,
                if h.content_limited {
                    ", content-limited"
                } else {
                    ""
                },
                h.sim_time,
                h.wall_s
            );
        });
        let r = repose::reading(r, g).map_err(|e| {
            eprintln!("γ = {g:.3} seed {seed}: {e}");
            format!("γ = {g} seed {seed}: {e}")
        });
        memo.lock().unwrap().insert(key, r.clone());
        r
    };
    // The two seeds of a γ run side by side (each heap on one thread, as the CLI runs it,
    // so the heaps are bit-identical to `dem repose --heap large`'s).
    // Ok(Some((mean, spread))), Ok(None) when both seeds are steeper than the heap measures.
    let mean_angle = |g: f64| -> Result<Option<(f64, f64)>, String> {
        let (a, b) = std::thread::scope(|s| {
            let second = s.spawn(|| heap(g, 2));
            (heap(g, 1), second.join().unwrap())
        });
        match (a?, b?) {
            (Reading::Angle(a), Reading::Angle(b)) => Ok(Some((0.5 * (a + b), (a - b).abs()))),
            (Reading::Steeper(_), Reading::Steeper(_)) => Ok(None),
            (x, y) => Err(format!(
                "γ = {g}: one seed has an angle, the other is steeper than measurable \
                 ({x:?}, {y:?})"
            )),
        }
    };
    calibration_identifies(TARGET_G, &CURVE_G, &mean_angle, "heap");
}

#[test]
#[ignore = "slow: 12 to 22 rotating drums of 842 class-C pellets at the paper's stiffness, 3.3 turns each, two at a time on two threads, 10 to 45 minutes each in release (589 to 2699 s) by the machine; its 14 drums took 80 minutes of wall in session 30, docs/dem.md"]
fn drum_calibration_recovers_a_known_surface_energy() {
    // The heap's calibration test on the rotating drum (`DrumCase::standard`, class C, the
    // paper's stiffness): same target (the angle at γ = 0.11 J/m²), curve and checks
    // (`calibration_identifies`). The reading is the drum's upper angle (the 90th
    // percentile of its samples, the angle the bed reaches before it avalanches), chosen on
    // a pilot of 0.3-turn drums (docs/dem.md, session 14) before this test ran: there the
    // mean (dynamic) angle moved by 1.5° from γ = 0 to 0.5, inside the seeds' noise, the
    // upper angle by 9°. Since session 16 the drum samples three turns (`DrumCase::standard`):
    // one turn proved too noisy for a factor-of-two check (sessions 15–16), its 90th
    // percentile scattering by about 1.5° from turn to turn of one drum, while over three
    // turns the angle rises by about 2.8° from γ = 0.11 to 0.22. Run at three turns
    // (session 17) it failed on one check: regula falsi, stopping at the first drum within
    // 5 %, returned γ = 0.222, within 5 % of the target angle but outside the curve's band
    // [0.056, 0.204]; 5 % of this angle is a factor of two in γ (docs/dem.md, "The slow drum
    // test at three turns"). Since session 30 the calibration goes on to the readings' noise
    // (`calibration_identifies`). Run so on 8aadd55 it recovers γ = 0.109, and fails on the
    // factor-of-two check: that build's curve gives the band [0.037, 0.194] (docs/dem.md,
    // "The drum calibration run to the readings' noise").
    use dem::scenario::drum::{self, DrumCase, DrumReading};
    use std::collections::BTreeMap;
    use std::sync::Mutex;
    const TARGET_G: f64 = 0.11;
    const CURVE_G: [f64; 5] = [0.0, 0.055, TARGET_G, 0.22, 0.5];
    let memo: Mutex<BTreeMap<(u64, u64), Result<f64, String>>> = Mutex::new(BTreeMap::new());
    let one = |g: f64, seed: u64| -> Result<f64, String> {
        let key = (g.to_bits(), seed);
        if let Some(r) = memo.lock().unwrap().get(&key) {
            return r.clone();
        }
        let cache = dem::rate_run::CaseCache::new(&cache_dir());
        let r = DrumCase::standard("C", g, seed)
            .and_then(|c| drum::run_cached(&c, 1, Some(&cache)))
            .map(|(d, cached)| {
                eprintln!(
                    "γ = {g:.3} seed {seed}: upper {:.2}°, mean {:.2}° ± {:.2}, lower {:.2}° \
                     ({} avalanches from {:.2}° to {:.2}° (NaN: none); R² {:.3}; bed turned \
                     {:.1}°; {} pellets; {:.2} s simulated, {:.0} s wall{})",
                    d.angle_p90_deg,
                    d.angle_deg,
                    d.angle_sd_deg,
                    d.angle_p10_deg,
                    d.avalanches,
                    d.avalanche_angle_deg.unwrap_or(f64::NAN),
                    d.rest_angle_deg.unwrap_or(f64::NAN),
                    d.r2_mean,
                    d.com_deg,
                    d.pellets,
                    d.sim_time,
                    d.wall_s,
                    if cached { ", from the case cache" } else { "" }
                );
                DrumReading::Upper.of(&d)
            })
            .map_err(|e| format!("γ = {g} seed {seed}: {e}"));
        memo.lock().unwrap().insert(key, r.clone());
        r
    };
    // Seeds 1 and 2 side by side, each drum on one thread (as `dem drum` runs it).
    let mean_angle = |g: f64| -> Result<Option<(f64, f64)>, String> {
        let (a, b) = std::thread::scope(|s| {
            let second = s.spawn(|| one(g, 2));
            (one(g, 1), second.join().unwrap())
        });
        let (a, b) = (a?, b?);
        Ok(Some((0.5 * (a + b), (a - b).abs())))
    };
    calibration_identifies(TARGET_G, &CURVE_G, &mean_angle, "drum");
}

/// The seed's calibration on a measured curve, and whether the angle identifies γ there:
/// `mean_angle(γ)` is Ok(Some((mean of two seeds, their spread))), Ok(None) when both seeds
/// are steeper than the test measures, or an error. The target is the angle at `target_g`;
/// the checks (see `repose_calibration_recovers_a_known_surface_energy`) are the seeds'
/// agreement within the 5 % band at every γ of `curve_g`, a 5 % band of γ that is one
/// resolved interval strictly inside the bracket [0, 0.5] and inside [γ/2, 2γ], and regula
/// falsi from the bracket, run until a reading is within the standard error of a two-seed
/// mean (pooled from the curve's seed pairs) of the target, returning a γ within 5 % and
/// within that band. `what` names the test's object in the messages.
fn calibration_identifies(
    target_g: f64,
    curve_g: &[f64],
    mean_angle: &dyn Fn(f64) -> Result<Option<(f64, f64)>, String>,
    what: &str,
) {
    let mut failures = Vec::new();
    let mut curve: Vec<(f64, f64)> = Vec::new();
    let mut spread: Vec<(f64, f64)> = Vec::new();
    // γ above which both seeds were steeper than the heap measures (the curve stops there).
    let mut steep_from = None;
    for &g in curve_g {
        match mean_angle(g) {
            Ok(Some((a, d))) => {
                curve.push((g, a));
                spread.push((g, d));
            }
            // Both seeds too steep to measure: fine above the target (the calibration
            // bisects towards such an end), a failure at or below it.
            Ok(None) if g > target_g => {
                steep_from.get_or_insert(g);
            }
            Ok(None) => failures.push(format!("γ = {g}: no angle at or below the target γ")),
            // A heap that does not form in one seed only, or a flank that cannot be
            // fitted, is a failure of the test, not a point of the curve.
            Err(e) => failures.push(format!("no angle: {e}")),
        }
    }
    let Some(&(_, target)) = curve.iter().find(|p| p.0 == target_g) else {
        panic!(
            "no angle at the target γ = {target_g}: {}",
            failures.join("\n")
        );
    };
    let tol = repose::TOLERANCE * target;
    let band = repose::band(&curve, target, repose::TOLERANCE);
    eprintln!(
        "target {target:.2}°, 5 % band ±{tol:.2}°; mean curve {curve:.2?}; seed spread \
         {spread:.2?}; γ band of the curve: {band:.3?}"
    );
    for &(g, d) in &spread {
        if d > tol {
            failures.push(format!(
                "γ = {g}: the two seeds differ by {d:.2}°, more than the 5 % band (±{tol:.2}°)"
            ));
        }
    }
    if band.iter().any(|b| b.0 <= 0.0 || b.1 >= 0.5) {
        failures.push(format!(
            "γ is not identifiable from the angle: the 5 % band {band:.3?} reaches an end of \
             [0, 0.5] (curve {curve:.2?})"
        ));
    }
    // Within 5 % of the angle must also mean within a factor of two of γ: a band wider than
    // [γ/2, 2γ] says the angle cannot tell the known γ from one twice or half as large.
    if band
        .iter()
        .any(|b| b.0 < 0.5 * target_g || b.1 > 2.0 * target_g)
    {
        failures.push(format!(
            "γ is not identified to a factor of two: the 5 % band {band:.3?} leaves \
             [{:.3}, {:.3}] (curve {curve:.2?})",
            0.5 * target_g,
            2.0 * target_g
        ));
    }
    if band.len() > 1 {
        failures.push(format!(
            "γ is not unique: the angle is within 5 % of the target on {} separate γ intervals \
             {band:.3?} (curve {curve:.2?})",
            band.len()
        ));
    }
    if let (Some(&(g_last, a_last)), Some(g_steep)) = (curve.last(), steep_from)
        && (a_last / target - 1.0).abs() <= repose::TOLERANCE
    {
        failures.push(format!(
            "the 5 % band's upper end is not resolved: γ = {g_last} is still within 5 % \
             ({a_last:.2}°) and γ = {g_steep} is steeper than measurable"
        ));
    }
    let mut f = |g: f64| match mean_angle(g) {
        Ok(Some((a, _))) => Ok(Reading::Angle(a)),
        Ok(None) => Ok(Reading::Steeper(format!(
            "γ = {g}: both seeds steeper than measurable"
        ))),
        Err(e) => Err(DemError::Config(e)),
    };
    // The calibration goes on until a reading is within one standard error of a two-seed
    // mean of the target, as the curve's own seed pairs estimate it (each pair's spread d
    // gives the seed-to-seed variance d²/2, pooled over the pairs; the mean of two has half
    // of it): stopping at the first reading within 5 % instead returns whichever γ of the
    // band the iteration lands on first, and at the band's edge the readings' noise decides
    // whether it is inside (session 17: γ = 0.222 for the known 0.11, 0.10° inside the
    // target's 5 % and 0.39° outside the curve's band).
    let se = (spread.iter().map(|&(_, d)| d * d).sum::<f64>() / (4.0 * spread.len() as f64)).sqrt();
    eprintln!("standard error of a two-seed mean from the curve's pairs: {se:.2}°");
    let stop = repose::Stop {
        converge_deg: Some(se),
        max_iter: 6,
    };
    let cal = repose::calibrate_with(&mut f, target, 0.0, 0.5, stop);
    eprintln!("calibration: {cal:?}");
    match cal {
        Err(e) => failures.push(format!("calibration failed: {e}")),
        Ok(c) => {
            if (c.angle_deg / target - 1.0).abs() > repose::TOLERANCE {
                failures.push(format!(
                    "calibrated {what} {:.2}° not within 5 %",
                    c.angle_deg
                ));
            }
            if !band
                .iter()
                .any(|b| b.0 <= c.surface_energy && c.surface_energy <= b.1)
            {
                failures.push(format!(
                    "recovered γ = {:.3} outside the curve's 5 % band {band:.3?}",
                    c.surface_energy
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
