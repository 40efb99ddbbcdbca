//! Slow checks (minutes each in release): run with
//! `cargo test -p dem --release --test slow -- --ignored --test-threads=1`.
//! Figures and outcomes are recorded in docs/dem.md.

use dem::scenario::hopper::{self, HopperCase};
use dem::scenario::repose::{self, HeapCase};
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

fn mean_rate(class: &str, baffle: f64, reps: u64) -> (f64, f64, usize) {
    let mut v = Vec::new();
    let mut clogged = 0;
    for s in 1..=reps {
        let d = hopper::run(&HopperCase::representative(class, 63.0, baffle, s), 2).unwrap();
        if d.clogged {
            clogged += 1;
        }
        v.push(d.rate_kg_s);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let sd =
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() as f64 - 1.0).max(1.0)).sqrt();
    (m, sd, clogged)
}

/// Mean of seeds 1..=3 of one case family, the three rates, and how many of them clogged.
fn three_seeds(f: &dyn Fn(u64) -> HopperCase) -> (f64, Vec<f64>, usize) {
    let runs: Vec<_> = (1..=3).map(|s| hopper::run(&f(s), 2).unwrap()).collect();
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
#[ignore = "slow: 15 hopper discharges at the paper's stiffness, about 5 hours in release on 2 cores"]
fn representative_case_choices_do_not_move_the_rate_beyond_its_error() {
    // Each variant undoes one choice of the representative case (class A, 28 mm, 63°):
    // bed mass and bin width, slice thickness (both doubled), rod resolution (grooves of
    // 5 % instead of 10 % of the sphere radius: 15 spheres for A instead of 11) and the time
    // step (10 % of the Rayleigh step instead of 20 %). The stiffness is the paper's in all
    // (the stiffness ladder below shows why). docs/dem.md records the outcome.
    use dem::scenario::hopper::RodSpheres;
    let base = |s: u64| HopperCase::representative("A", 63.0, 28.0, s);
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
    let finer = |s: u64| HopperCase {
        rod: RodSpheres::MaxGroove(0.05),
        ..base(s)
    };
    let shorter_step = |s: u64| HopperCase {
        dt_fraction: 0.1,
        ..base(s)
    };
    let variants: [(&str, &dyn Fn(u64) -> HopperCase); 4] = [
        ("deeper", &deeper),
        ("thicker", &thicker),
        ("finer rods", &finer),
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

/// The cheapest case that shows the stiffness and shape effects (class A, 28 mm, 120 g in
/// an 80 mm bin, 0.8 s window: the representative case of the first table), at shear
/// moduli × `k`, surface energy scaled by k^`exponent` (or replaced by `gamma`), with the
/// representative case's rods unless `rod` is given.
fn cheap(
    s: u64,
    k: f64,
    exponent: f64,
    gamma: Option<f64>,
    rod: Option<dem::scenario::hopper::RodSpheres>,
) -> HopperCase {
    let base = HopperCase::representative("A", 63.0, 28.0, s);
    HopperCase {
        fill_kg: 0.12,
        trunc_width: 0.08,
        max_flow_time: 0.8,
        stiffness_scale: k,
        cohesion_exponent: exponent,
        surface_energy: gamma,
        rod: rod.unwrap_or(base.rod),
        ..base
    }
}

#[test]
#[ignore = "slow: 18 hopper discharges of the cheap case, about 50 minutes in release on 2 cores"]
fn stiffness_ladder_converges_to_the_paper_stiffness() {
    // Shear moduli × s for s = 0.02 and 0.1 against s = 1 (the paper's modulus), rods of the
    // representative case (A: 11 spheres), with the surface energy scaled by s^(2/5)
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
    // The seed's six spheres leave class A's rod grooves of half the sphere radius; the
    // representative case's 11 (grooves of 10 %) must give the rate of 16 (4 %) within the
    // stated error, with the same outcome. Six is run for the record: it is the reading of
    // the seed that the paper's package flows with and ours jams with.
    use dem::scenario::hopper::RodSpheres;
    let run = |n: usize| three_seeds(&|s| cheap(s, 1.0, 0.0, None, Some(RodSpheres::Fixed(n))));
    let (r16, v16, c16) = run(16);
    eprintln!("16 spheres: {r16:.4} kg/s {v16:.3?}, {c16}/3 clogged");
    let (r11, v11, c11) = run(11);
    eprintln!("11 spheres: {r11:.4} kg/s {v11:.3?}, {c11}/3 clogged");
    let (r6, v6, c6) = run(6);
    eprintln!("6 spheres: {r6:.4} kg/s {v6:.3?}, {c6}/3 clogged");
    within_stated_error("11 vs 16 spheres", (r11, c11), (r16, c16)).unwrap();
}

#[test]
#[ignore = "slow: 27 hopper discharges of the representative case at the paper's stiffness, about 4 hours in release on 2 cores"]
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
#[ignore = "slow: up to 9 heaps, about 10 minutes in release"]
fn repose_calibration_recovers_a_known_surface_energy() {
    // Self-consistency: the angle produced at γ = 0.15 J/m² is the target; bisection from
    // [0, 0.5] must return a γ whose heap is within 5 % of it.
    let base = HeapCase {
        class: "A".into(),
        surface_energy: 0.15,
        pellets: 600,
        slice: 0.04,
        column_width: 0.06,
        stiffness_scale: 0.1,
        seed: 1,
    };
    let target = repose::run(&base, 2).unwrap().angle_deg;
    eprintln!("heap at γ = 0.15: {target:.1}°");
    let (g, a) = repose::calibrate(&base, target, 0.0, 0.5, 8, 2).unwrap();
    eprintln!("calibrated γ = {g:.3} J/m², angle {a:.1}°");
    assert!((a / target - 1.0).abs() < 0.05);
}
