//! Fast checks of the opt-in contact models of the review of revision 2: the damping of a
//! rod's parallel sphere contacts (`ContactDamping`), the Coulomb rule's stored spring
//! (`CoulombLimit`) and the damping's pull at a contact's end (`DampingTension`). Class-A
//! rods (six spheres, 3.21 × 17.14 mm), no friction and no rolling friction in the
//! impacts, 0.5 m/s, no gravity. Under a second in debug builds.

mod common;

use dem::V3;
use dem::clump::Clump;
use dem::contact::{
    ContactDamping, ContactInput, CoulombLimit, DampingTension, History, PairParams, RollingModel,
    contact_force,
};
use dem::material::{MaterialDb, rayleigh_dt};
use dem::world::{Config, World};
use nalgebra::{UnitQuaternion, Vector3};

const D: f64 = 3.21e-3;
const L: f64 = 17.14e-3;
const R: f64 = 0.5 * D;

fn config(damping: ContactDamping) -> Config {
    let a = MaterialDb::paper().class("A").unwrap().solid;
    let mut cfg = Config::new(
        0.2 * rayleigh_dt(1.5e-3, &a),
        V3::new(-0.03, -0.03, -0.03),
        V3::new(0.03, 0.03, 0.04),
    );
    cfg.gravity = V3::zeros();
    cfg.rolling = RollingModel::None;
    cfg.contact_damping = damping;
    cfg
}

/// Restitution of a rod dropped at 0.5 m/s onto a steel floor, tilted by `tilt_deg` about
/// y, measured at the first-touching sphere's lowest point (the velocity along the normal
/// after the last contact over the one before). Input e = 0.46 (pellet–steel).
fn rod_on_steel(damping: ContactDamping, tilt_deg: f64) -> f64 {
    let db = MaterialDb::paper();
    let a = db.class("A").unwrap().solid;
    let pw = PairParams {
        friction: 0.0,
        ..PairParams::new(&a, &db.steel, &db.pellet_steel, 0.0)
    };
    let rod = Clump::pellet(D, L, a.density);
    let mut w = World::new(config(damping), 1, pw).unwrap();
    w.add_mesh(common::floor_mesh(0.05), vec![pw]);
    let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -tilt_deg.to_radians());
    let low = |k: usize| (q * rod.offsets[k]).z;
    let k = (0..rod.offsets.len())
        .min_by(|&i, &j| low(i).total_cmp(&low(j)))
        .unwrap();
    let id = w.add_body(
        &rod,
        0,
        V3::new(0.0, 0.0, R + 1e-4 - low(k)),
        q,
        V3::new(0.0, 0.0, -0.5),
    );
    let vpt = |w: &World| {
        let b = &w.bodies[id];
        let o = b.q * rod.offsets[k] - V3::z() * R;
        (b.vel + b.omega.cross(&o)).z
    };
    let v0 = vpt(&w);
    let mut touched = false;
    for _ in 0..20000 {
        w.run(1).unwrap();
        let c = w.wall_contacts().len();
        touched |= c > 0;
        if touched && c == 0 {
            break;
        }
    }
    assert!(touched);
    -vpt(&w) / v0
}

/// Restitution of two parallel rods side by side meeting at 0.5 m/s (six sphere
/// contacts in parallel). Input e = 0.36 (pellet–pellet).
fn rod_pair(damping: ContactDamping) -> f64 {
    let db = MaterialDb::paper();
    let a = db.class("A").unwrap().solid;
    let pp = PairParams {
        friction: 0.0,
        ..PairParams::new(&a, &a, &db.pellet_pellet, 0.0)
    };
    let rod = Clump::pellet(D, L, a.density);
    let mut w = World::new(config(damping), 1, pp).unwrap();
    let q = UnitQuaternion::identity();
    w.add_body(&rod, 0, V3::zeros(), q, V3::y() * 0.25);
    w.add_body(
        &rod,
        0,
        V3::new(0.0, 2.0 * R + 1e-4, 0.0),
        q,
        -V3::y() * 0.25,
    );
    let mut touched = false;
    for _ in 0..20000 {
        w.run(1).unwrap();
        let c = w.n_contacts();
        touched |= c > 0;
        if touched && c == 0 {
            break;
        }
    }
    assert!(touched);
    (w.bodies[1].vel - w.bodies[0].vel).y / 0.5
}

#[test]
fn effective_mass_damping_gives_a_rod_the_input_restitution() {
    // Default (`Body`): every sphere contact is damped with the whole body mass, so six
    // parallel contacts are over-damped by about √6 in the damping ratio (flat rod on
    // steel; side by side each rod's mass damps all six pairs, worse still). The numbers
    // are revision 2's model, which the shipped table was computed with: pinned so that a
    // change to the default shows here.
    let flat = rod_on_steel(ContactDamping::Body, 0.0);
    let pair = rod_pair(ContactDamping::Body);
    eprintln!("e: flat {flat:.4}, pair {pair:.4} (body)");
    assert!(
        (flat - 0.086).abs() < 0.002,
        "flat rod, body damping: e {flat}"
    );
    assert!(
        (pair - 0.018).abs() < 0.002,
        "rod pair, body damping: e {pair}"
    );
    // `Effective`: the parallel contacts share one contact's damping at the pair's summed
    // stiffness and effective mass. Tolerance ±8 % of the input: the damping is shared by
    // the contacts' current stiffness weights √(R*δ), a proxy that is exact only while the
    // six overlaps are equal; the sphere contacts start within a step or two of each
    // other, and a rod that rocks on landing (a tilt's second contact) couples rotation
    // into the normal mode. Measured: 2–3 % under the input.
    let flat = rod_on_steel(ContactDamping::Effective, 0.0);
    let pair = rod_pair(ContactDamping::Effective);
    assert!(
        (flat / 0.46 - 1.0).abs() < 0.08,
        "flat rod, effective damping: e {flat} (input 0.46)"
    );
    assert!(
        (pair / 0.36 - 1.0).abs() < 0.08,
        "rod pair, effective damping: e {pair} (input 0.36)"
    );
    // A rod tilted by 30° hits with one end sphere, whose effective mass along the normal
    // is M/(1 + M (r×n)ᵀI⁻¹(r×n)), about a third of M: the body-mass damping over-damps
    // it (0.269, pinned), the effective mass gives the input within the same tolerance.
    let tilt = rod_on_steel(ContactDamping::Effective, 30.0);
    assert!(
        (tilt / 0.46 - 1.0).abs() < 0.08,
        "30° rod, effective damping: e {tilt} (input 0.46)"
    );
    let tilt_body = rod_on_steel(ContactDamping::Body, 30.0);
    eprintln!(
        "e: flat {flat:.3}, pair {pair:.3}, 30° {tilt:.3} (effective); 30° {tilt_body:.3} (body)"
    );
    assert!(
        (tilt_body - 0.269).abs() < 0.01,
        "30° rod, body: {tilt_body}"
    );
}

#[test]
fn spring_capped_coulomb_rule_never_pushes_along_the_slip() {
    // The reviewer's decelerating slide: a class-A sphere (m 1.6e-4 kg) on steel at a
    // light load (δ = 2.02e-7 m, μF_n = 7.85e-5 N), sliding at 0.5 m/s for 200 steps of
    // 0.2 t_R, then slowed by dv in one step. The `Total` rule has stored a spring of
    // −v γ_t/k_t scale against the force, so a drop of a few per cent gives a force
    // along the slip (pinned: the default's defect); the spring-capped rule and the
    // LIGGGHTS rule oppose it at μF_n.
    let db = MaterialDb::paper();
    let a = db.class("A").unwrap().solid;
    let base = PairParams::new(&a, &db.steel, &db.pellet_steel, 0.0);
    let r = 1.6e-3;
    let dt = 0.2 * rayleigh_dt(r, &a);
    let input = |v: f64| ContactInput {
        n: V3::z(),
        delta: 2.0214279114300295e-7,
        r_eff: r,
        m_eff: 1.6e-4,
        v_rel: V3::new(v, 0.0, 0.0),
    };
    let slide = |rule: CoulombLimit, dv: f64| {
        let p = PairParams {
            coulomb_limit: rule,
            ..base
        };
        let mut h = History::default();
        for _ in 0..200 {
            contact_force(&p, &input(0.5), &mut h, dt);
        }
        let o = contact_force(&p, &input(0.5 - dv), &mut h, dt);
        (o.force.x, p.friction * o.force.z)
    };
    let mut along = 0;
    for dv in [0.0, 0.005, 0.015, 0.02, 0.03, 0.05, 0.1, 0.3] {
        let (ft, limit) = slide(CoulombLimit::Total, dv);
        assert!(
            (ft.abs() - limit).abs() < 1e-6 * limit,
            "Total, dv {dv}: {ft}"
        );
        along += (ft > 0.0) as usize;
        eprintln!("Total, dv {dv}: F_t {ft:+.3e} (μF_n {limit:.3e})");
        for rule in [CoulombLimit::SpringCapped, CoulombLimit::Spring] {
            let (ft, limit) = slide(rule, dv);
            assert!(
                (ft + limit).abs() < 1e-6 * limit,
                "{rule:?}, dv {dv}: F_t {ft:e} against μF_n {limit:e}"
            );
        }
    }
    assert!(
        along >= 3,
        "Total pushed along the slip at {along} of 8 drops"
    );
    // Sticking (a slow creep within the elastic range), the spring-capped rule is the
    // `Total` rule to the bit: it differs only once the limit is reached.
    let creep = |rule: CoulombLimit| {
        let p = PairParams {
            coulomb_limit: rule,
            ..base
        };
        let mut h = History::default();
        let o = contact_force(&p, &input(1e-6), &mut h, dt);
        (o.force, h.shear)
    };
    assert_eq!(
        creep(CoulombLimit::Total),
        creep(CoulombLimit::SpringCapped)
    );
}

/// A class-A sphere dropped at 0.5 m/s onto steel: (restitution, fraction of the contact's
/// steps with a pulling normal force, the most negative normal force over the largest).
fn sphere_on_steel(tension: DampingTension) -> (f64, f64, f64) {
    let db = MaterialDb::paper();
    let a = db.class("A").unwrap().solid;
    let pw = PairParams {
        friction: 0.0,
        damping_tension: tension,
        ..PairParams::new(&a, &db.steel, &db.pellet_steel, 0.0)
    };
    let mut w = World::new(config(ContactDamping::Body), 1, pw).unwrap();
    w.add_mesh(common::floor_mesh(0.05), vec![pw]);
    let sphere = Clump::sphere(R, a.density);
    let q = UnitQuaternion::identity();
    w.add_body(&sphere, 0, V3::new(0.0, 0.0, R + 1e-5), q, -V3::z() * 0.5);
    let (mut steps, mut pulling, mut fmin, mut fmax) = (0, 0, 0.0f64, 0.0f64);
    let mut touched = false;
    for _ in 0..20000 {
        w.run(1).unwrap();
        let c = w.wall_contacts().len();
        touched |= c > 0;
        if c > 0 {
            let f = w.wrench[0].force.z;
            steps += 1;
            pulling += (f < 0.0) as usize;
            fmin = fmin.min(f);
            fmax = fmax.max(f);
        }
        if touched && c == 0 {
            break;
        }
    }
    (
        w.bodies[0].vel.z / 0.5,
        pulling as f64 / steps as f64,
        fmin / fmax,
    )
}

#[test]
fn clamped_damping_tension_keeps_a_contact_without_cohesion_from_pulling() {
    // Default (`Pull`): the damping outweighs the Hertz force as the overlap closes, and
    // the contact pulls over the last fifth or so of its steps (revision 2's model,
    // pinned). `Clamp`: never below 0; the rebound is a little livelier (the pull no
    // longer brakes the separation), as with LIGGGHTS's `limitForce`.
    let (e_pull, frac, ratio) = sphere_on_steel(DampingTension::Pull);
    let (e_clamp, frac_c, ratio_c) = sphere_on_steel(DampingTension::Clamp);
    eprintln!(
        "pull: e {e_pull:.4}, pulling {frac:.3} of steps, min/max F_n {ratio:.4}; \
         clamp: e {e_clamp:.4}, {frac_c:.3}, {ratio_c:.4}"
    );
    assert!(frac > 0.15 && frac < 0.3 && ratio < 0.0, "{frac} {ratio}");
    assert!(frac_c == 0.0 && ratio_c == 0.0, "{frac_c} {ratio_c}");
    assert!(
        e_clamp > e_pull && e_clamp < e_pull * 1.2,
        "{e_clamp} vs {e_pull}"
    );
}

#[test]
fn effective_mass_damping_runs_bit_identical_in_serial_and_parallel() {
    // The damping masses come from a pass over the bodies (pairs and walls) before the
    // forces; its work split depends on the data only, so 1 and 2 threads agree bitwise.
    let run = |threads: usize| {
        let db = MaterialDb::paper();
        let a = db.class("A").unwrap().solid;
        let pp = PairParams::new(&a, &a, &db.pellet_pellet, 0.0);
        let pw = PairParams::new(&a, &db.steel, &db.pellet_steel, 0.0);
        let mut cfg = config(ContactDamping::Effective);
        cfg.gravity = V3::new(0.0, 0.0, -9.81);
        cfg.rolling = RollingModel::Cdt;
        cfg.chunk = 2;
        let mut w = World::new(cfg, 1, pp).unwrap();
        w.set_threads(threads).unwrap();
        w.add_mesh(common::floor_mesh(0.05), vec![pw]);
        let rod = Clump::pellet(D, L, a.density);
        // A layer of rods along x just above the floor, a crossing layer along y above it
        // (with a tilt), all falling: flat and crossed rod pairs, rods on the floor.
        for k in 0..4 {
            let y = (k as f64 - 1.5) * (D + 2e-3);
            let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.05 * k as f64);
            w.add_body(
                &rod,
                0,
                V3::new(0.0, y, R + 2e-4),
                q,
                V3::new(0.0, 0.0, -0.3),
            );
            let q = UnitQuaternion::from_euler_angles(0.1 * k as f64, 0.0, 1.5);
            let x = (k as f64 - 1.5) * 4e-3;
            w.add_body(
                &rod,
                0,
                V3::new(x, 0.0, 3.0 * R + 1e-3),
                q,
                V3::new(0.0, 0.0, -0.3),
            );
        }
        let (mut pairs, mut walls) = (0, 0);
        for _ in 0..15 {
            w.run(100).unwrap();
            pairs = pairs.max(w.pair_contacts().len());
            walls = walls.max(w.wall_contacts().len());
        }
        eprintln!("{threads} threads: up to {pairs} pair and {walls} wall contacts");
        assert!(
            pairs >= 2 && walls >= 6,
            "{pairs} pair, {walls} wall contacts"
        );
        w.bodies
            .iter()
            .map(|b| (b.pos, b.vel, b.omega))
            .collect::<Vec<_>>()
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a, b);
}
