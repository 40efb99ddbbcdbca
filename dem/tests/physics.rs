//! Fast physics checks of the engine against analytic results: restitution (sphere–sphere and
//! sphere–wall), the sliding threshold on an incline, JKR adhesion holding a contact (sphere
//! pairs and a cohesive wall's neck and pull-off force), rolling
//! friction deceleration (both rolling forms, both loads of a cohesive contact, and both arms
//! of the directional torque, on a rod's wall contacts and at a pair contact), free rotation of a clump, energy conservation
//! without damping, bit-identical serial and parallel runs, runs that do not depend on how
//! they are split into calls, a snapshot that restores the contact histories, and the
//! shared pellet contacts (`ClumpContacts::Shared`: one contact's force per body pair,
//! overlap-weighted, serial = parallel). Each runs
//! in about a second in debug builds.

mod common;

use dem::V3;
use dem::clump::{Clump, Rng};
use dem::contact::{ClumpContacts, PairParams, RollingArm, RollingLoad, RollingModel};
use dem::material::{MaterialDb, PairCoeffs, Solid, rayleigh_dt};
use dem::mesh::Mesh;
use dem::world::{Config, World};
use nalgebra::UnitQuaternion;

fn pellet_solid() -> Solid {
    MaterialDb::paper().class("A").unwrap().solid
}

fn coeffs(e: f64, mu: f64, mur: f64) -> PairCoeffs {
    PairCoeffs {
        restitution: e,
        friction: mu,
        rolling_friction: mur,
    }
}

fn world(dt: f64, pp: PairParams, rolling: RollingModel) -> World {
    // A small grid box keeps the per-step cell clearing cheap in debug builds.
    let mut cfg = Config::new(dt, V3::new(-0.02, -0.01, -0.01), V3::new(0.02, 0.01, 0.01));
    cfg.gravity = V3::zeros();
    cfg.rolling = rolling;
    World::new(cfg, 1, pp).unwrap()
}

fn floor(w: &mut World, pw: PairParams) {
    w.add_mesh(common::floor_mesh(0.05), vec![pw]);
}

const R: f64 = 1.6e-3;

fn dt() -> f64 {
    0.2 * rayleigh_dt(R, &pellet_solid())
}

#[test]
fn restitution_two_spheres_matches_input() {
    // Hertz with the √(5/6)β damping law gives a speed-independent restitution close to e;
    // Tsuji-type damping on a Hertz spring reproduces e within about 2 % for e in
    // 0.3..0.9, so 3 % is the tolerance.
    let s = pellet_solid();
    for (e, v) in [(0.36, 0.5), (0.36, 2.0), (0.8, 1.0)] {
        let pp = PairParams::new(&s, &s, &coeffs(e, 0.0, 0.0), 0.0);
        let mut w = world(dt(), pp, RollingModel::None);
        let c = Clump::sphere(R, s.density);
        let q = UnitQuaternion::identity();
        w.add_body(
            &c,
            0,
            V3::new(-R - 1e-5, 0.0, 0.0),
            q,
            V3::new(v / 2.0, 0.0, 0.0),
        );
        w.add_body(
            &c,
            0,
            V3::new(R + 1e-5, 0.0, 0.0),
            q,
            V3::new(-v / 2.0, 0.0, 0.0),
        );
        w.run(3000).unwrap();
        assert!(w.n_contacts() == 0, "still in contact");
        let rel = w.bodies[1].vel.x - w.bodies[0].vel.x;
        let got = rel / v;
        assert!((got / e - 1.0).abs() < 0.03, "e={e} v={v}: got {got}");
        // Momentum is conserved exactly by the pairwise sum (Newton's third law).
        assert!(w.momentum().norm() < 1e-12 * c.mass * v);
    }
}

#[test]
fn restitution_sphere_wall_matches_input() {
    let db = MaterialDb::paper();
    let s = pellet_solid();
    let pw = PairParams::new(&s, &db.steel, &db.pellet_steel, 0.0);
    let mut w = world(dt(), pw, RollingModel::None);
    floor(&mut w, pw);
    let c = Clump::sphere(R, s.density);
    w.add_body(
        &c,
        0,
        V3::new(0.0, 0.0, R + 1e-5),
        UnitQuaternion::identity(),
        V3::new(0.0, 0.0, -1.0),
    );
    w.run(3000).unwrap();
    let got = w.bodies[0].vel.z / 1.0;
    // Same tolerance as the two-sphere case (same damping law, m* = m).
    assert!(
        (got / db.pellet_steel.restitution - 1.0).abs() < 0.03,
        "got {got}"
    );
}

/// A class-A-sized pellet resting on a steel floor under gravity tilted by `alpha`
/// (equivalent to an incline), axis along the slope; returns (mean acceleration along the
/// slope over 0.02..0.05 s, displacement).
fn incline(alpha_deg: f64, mu: f64) -> (f64, f64) {
    let db = MaterialDb::paper();
    let s = pellet_solid();
    let pw = PairParams::new(&s, &db.steel, &coeffs(0.46, mu, 0.0), 0.0);
    let mut w = world(dt(), pw, RollingModel::Directional);
    floor(&mut w, pw);
    let a = alpha_deg.to_radians();
    w.cfg.gravity = V3::new(9.81 * a.sin(), 0.0, -9.81 * a.cos());
    let c = Clump::pellet(3.2e-3, 17.0e-3, s.density);
    let id = w.add_body(
        &c,
        0,
        V3::new(0.0, 0.0, 1.6e-3),
        UnitQuaternion::identity(),
        V3::zeros(),
    );
    let dt = w.cfg.dt;
    let steps = |t: f64| (t / dt).round() as u64;
    w.run(steps(0.02)).unwrap();
    let (x0, v0) = (w.bodies[id].pos.x, w.bodies[id].vel.x);
    w.run(steps(0.03)).unwrap();
    let (x1, v1) = (w.bodies[id].pos.x, w.bodies[id].vel.x);
    ((v1 - v0) / 0.03, x1 - x0)
}

#[test]
fn sliding_starts_at_the_friction_angle() {
    let mu: f64 = 0.30;
    let phi = mu.atan().to_degrees();
    // 2° below the friction angle: held by the tangential springs (creep < 10 µm).
    let (a, dx) = incline(phi - 2.0, mu);
    assert!(
        dx.abs() < 1e-5 && a.abs() < 0.05,
        "stuck case moved: a={a} dx={dx}"
    );
    // 3° above: slides at g (sin α − μ cos α) within 5 % (spring ring-down and the
    // damping of the six contacts are the only deviations).
    let al = (phi + 3.0f64).to_radians();
    let exact = 9.81 * (al.sin() - mu * al.cos());
    let (a, _) = incline(phi + 3.0, mu);
    assert!((a / exact - 1.0).abs() < 0.05, "slide: {a} vs {exact}");
}

#[test]
fn jkr_contact_holds_two_spheres_together_at_rest() {
    // Two cohesive spheres released at rest just touching settle at the JKR zero-load
    // overlap (a positive one); they stay together instead of separating. The neck at
    // δ < 0 is `jkr_neck_holds_past_zero_overlap_and_breaks_at_its_limit`.
    let s = pellet_solid();
    let pp = PairParams::new(&s, &s, &coeffs(0.36, 0.41, 0.0), 0.15);
    let mut w = world(dt(), pp, RollingModel::None);
    let c = Clump::sphere(R, s.density);
    let q = UnitQuaternion::identity();
    w.add_body(&c, 0, V3::new(-R, 0.0, 0.0), q, V3::new(0.01, 0.0, 0.0));
    w.add_body(&c, 0, V3::new(R, 0.0, 0.0), q, V3::new(-0.01, 0.0, 0.0));
    w.run(4000).unwrap();
    assert_eq!(w.n_contacts(), 1, "cohesive contact lost");
    // Pulled apart faster than the adhesion can hold (kinetic energy ≫ adhesion work),
    // they separate.
    let c2 = PairParams::new(&s, &s, &coeffs(0.36, 0.41, 0.0), 0.0);
    let mut w2 = world(dt(), c2, RollingModel::None);
    w2.add_body(&c, 0, V3::new(-R, 0.0, 0.0), q, V3::new(0.01, 0.0, 0.0));
    w2.add_body(&c, 0, V3::new(R, 0.0, 0.0), q, V3::new(-0.01, 0.0, 0.0));
    w2.run(4000).unwrap();
    assert!(w2.n_contacts() == 0, "non-cohesive pair stuck");
}

#[test]
fn jkr_neck_holds_past_zero_overlap_and_breaks_at_its_limit() {
    // Two cohesive spheres in contact, pulled apart at a constant 2 mm/s (so heavy that
    // the adhesion cannot change their speed: the pipeline sees a prescribed separation):
    // the contact holds at δ < 0, pulling, and breaks where δ passes the breaking overlap
    // δ_c, within one step's travel. Pushed back together from apart, no contact forms
    // until δ reaches 0 (JKR's hysteresis).
    let s = pellet_solid();
    let pp = PairParams::new(&s, &s, &coeffs(0.36, 0.41, 0.0), 0.15);
    let r_eff = R / 2.0;
    let dc = pp.break_overlap(r_eff);
    assert!(dc < -1e-7, "no neck to test: δ_c = {dc:e}");
    let dt = dt();
    let v = 2e-3;
    let step = 2.0 * v * dt;
    let heavy = Clump::sphere(R, s.density * 1e12);
    let q = UnitQuaternion::identity();
    let gap = |w: &World| 2.0 * R - (w.bodies[1].pos.x - w.bodies[0].pos.x);
    let start = |delta: f64, sign: f64| {
        let mut w = world(dt, pp, RollingModel::None);
        let x = R - 0.5 * delta;
        w.add_body(
            &heavy,
            0,
            V3::new(-x, 0.0, 0.0),
            q,
            V3::new(-sign * v, 0.0, 0.0),
        );
        w.add_body(
            &heavy,
            0,
            V3::new(x, 0.0, 0.0),
            q,
            V3::new(sign * v, 0.0, 0.0),
        );
        w
    };
    // Apart: from δ = +1 µm through 0 to the break.
    let mut w = start(1e-6, 1.0);
    let (mut last_held, mut pulled) = (f64::INFINITY, false);
    for _ in 0..((1e-6 - dc) / step * 1.5) as usize {
        w.step().unwrap();
        let delta = gap(&w);
        if w.n_contacts() == 1 {
            last_held = delta;
            // The force on the right sphere points to −x: adhesion pulls.
            pulled |= delta < 0.0 && w.wrench[1].force.x < 0.0;
        }
    }
    assert!(pulled, "the neck never pulled at δ < 0");
    assert!(
        (last_held - dc).abs() <= 1.01 * step,
        "held last at δ = {last_held:e}, the breaking overlap is {dc:e} (step {step:e})"
    );
    assert_eq!(w.n_contacts(), 0, "never broke");
    // Together: from δ = 0.8 δ_c (inside the neck's range, but apart) to δ > 0.
    let mut w = start(0.8 * dc, -1.0);
    let mut formed_at = None;
    for _ in 0..((-0.8 * dc) / step * 2.0) as usize + 2 {
        w.step().unwrap();
        if w.n_contacts() == 1 && formed_at.is_none() {
            formed_at = Some(gap(&w));
        }
    }
    let formed_at = formed_at.expect("no contact formed");
    assert!(
        (0.0..=step).contains(&formed_at),
        "formed at δ = {formed_at:e}, not at δ = 0"
    );
}

#[test]
fn jkr_wall_neck_pulls_to_the_pull_off_force_and_breaks_at_its_limit() {
    // A cohesive pellet–steel pair (`HopperCase::wall_surface_energy`): a sphere so heavy
    // that the adhesion cannot change its speed, lifted off a steel floor at a constant
    // 2 mm/s from 1 µm of overlap. The wall is a flat body of infinite radius, so R* is the
    // sphere's radius: the contact must pull at δ < 0 with at most the load-controlled
    // pull-off force 3/2 π w R (which the displacement-controlled path passes through; the
    // overlap changes by 4e-11 m a step, so the largest pull sampled is within 0.5 % of it),
    // and break where δ passes the breaking overlap δ_c(R) within one step's travel.
    // Lowered back from inside the neck's range, no contact forms before δ = 0. Without
    // the wall's surface energy the same lift never pulls.
    let db = MaterialDb::paper();
    let s = pellet_solid();
    let dt = dt();
    let v = 2e-3;
    let step = v * dt;
    let heavy = Clump::sphere(R, s.density * 1e12);
    let q = UnitQuaternion::identity();
    let start = |gamma: f64, delta: f64, sign: f64| {
        // Restitution 1: no damping force (which the heavy sphere's mass would make huge),
        // so the normal force is the JKR force alone.
        let pw = PairParams::new(&s, &db.steel, &coeffs(1.0, 0.30, 0.0), gamma);
        let pp = PairParams::new(&s, &s, &coeffs(0.36, 0.41, 0.0), 0.0);
        let mut w = world(dt, pp, RollingModel::None);
        floor(&mut w, pw);
        w.add_body(
            &heavy,
            0,
            V3::new(0.0, 0.0, R - delta),
            q,
            V3::new(0.0, 0.0, sign * v),
        );
        (w, pw)
    };
    let gap = |w: &World| R - w.bodies[0].pos.z;
    let (mut w, pw) = start(0.15, 1e-6, 1.0);
    let dc = pw.break_overlap(R);
    assert!(dc < -1e-7, "no neck to test: δ_c = {dc:e}");
    let (mut last_held, mut max_pull) = (f64::INFINITY, 0.0f64);
    for _ in 0..((1e-6 - dc) / step * 1.2) as usize {
        w.step().unwrap();
        if w.wall_contacts().len() == 1 {
            last_held = gap(&w);
            max_pull = max_pull.max(-w.wrench[0].force.z);
        }
    }
    let fc = pw.pull_off_force(R);
    assert!(
        max_pull <= fc * (1.0 + 1e-9) && max_pull > 0.995 * fc,
        "largest pull {max_pull:e} N, the pull-off force 3/2 π w R is {fc:e} N"
    );
    assert!(
        (last_held - dc).abs() <= 1.01 * step,
        "held last at δ = {last_held:e}, the breaking overlap is {dc:e} (step {step:e})"
    );
    assert!(w.wall_contacts().is_empty(), "never broke");
    assert_eq!(w.wrench[0].force.z, 0.0, "a force after the break");
    // Lowered from δ = 0.8 δ_c (inside the neck's range, but apart) to δ > 0.
    let (mut w, _) = start(0.15, 0.8 * dc, -1.0);
    let mut formed_at = None;
    for _ in 0..((-0.8 * dc) / step * 2.0) as usize + 2 {
        w.step().unwrap();
        if !w.wall_contacts().is_empty() && formed_at.is_none() {
            formed_at = Some(gap(&w));
        }
    }
    let formed_at = formed_at.expect("no contact formed");
    assert!(
        (0.0..=step).contains(&formed_at),
        "formed at δ = {formed_at:e}, not at δ = 0"
    );
    // Without wall cohesion the lift never pulls.
    let (mut w, _) = start(0.0, 1e-6, 1.0);
    for _ in 0..((1e-6 - dc) / step * 1.2) as usize {
        w.step().unwrap();
        assert!(w.wrench[0].force.z >= 0.0, "a non-cohesive wall pulled");
    }
}

fn rolling_deceleration(model: RollingModel) -> f64 {
    let db = MaterialDb::paper();
    let s = pellet_solid();
    let pw = PairParams::new(&s, &db.steel, &db.pellet_steel, 0.0);
    let mut w = world(dt(), pw, model);
    w.cfg.gravity = V3::new(0.0, 0.0, -9.81);
    floor(&mut w, pw);
    let c = Clump::sphere(R, s.density);
    // Start resting on the floor (static overlap mg) and rolling without slip at 0.2 m/s.
    let d0 = (3.0 * c.mass * 9.81 / (4.0 * pw.e_star * R.sqrt())).powf(2.0 / 3.0);
    let id = w.add_body(
        &c,
        0,
        V3::new(0.0, 0.0, R - d0),
        UnitQuaternion::identity(),
        V3::new(0.2, 0.0, 0.0),
    );
    w.set_omega(id, V3::new(0.0, 0.2 / R, 0.0));
    let n = (0.01 / w.cfg.dt) as u64;
    w.run(n).unwrap();
    let v0 = w.bodies[id].vel.x;
    w.run(5 * n).unwrap();
    (v0 - w.bodies[id].vel.x) / 0.05
}

#[test]
fn rolling_friction_decelerates_at_five_sevenths_mu_r_g() {
    // Rolling without slip against a constant torque μr m g R: a = μr g / (1 + I/(mR²))
    // = 5/7 μr g. Tolerance 5 %: the tangential spring adds a small oscillation.
    let exact = 5.0 / 7.0 * 0.12 * 9.81;
    for m in [RollingModel::Directional, RollingModel::Cdt] {
        let a = rolling_deceleration(m);
        assert!((a / exact - 1.0).abs() < 0.05, "{m:?}: {a} vs {exact}");
    }
    assert!(rolling_deceleration(RollingModel::None).abs() < 0.02 * exact);
}

/// A class-C six-sphere rod lying along x on a frictionless steel floor under gravity,
/// spinning about the vertical at 50 rad/s against the directional rolling torque with
/// `arm`: its spin-down rate (rad/s²), and the rod.
fn rod_spin_down(arm: RollingArm) -> (f64, Clump, PairParams) {
    let db = MaterialDb::paper();
    let class = db.class("C").unwrap();
    let s = class.solid;
    let mut coeffs = db.pellet_steel;
    coeffs.friction = 0.0;
    let pw = PairParams::new(&s, &db.steel, &coeffs, 0.0);
    let r = class.diameter_mean / 2.0;
    let mut cfg = Config::new(
        0.2 * rayleigh_dt(r, &s),
        V3::new(-0.02, -0.02, -0.01),
        V3::new(0.02, 0.02, 0.02),
    );
    cfg.rolling = RollingModel::Directional;
    cfg.rolling_arm = arm;
    let mut w = World::new(cfg, 1, pw).unwrap();
    floor(&mut w, pw);
    let c = Clump::pellet(class.diameter_mean, class.length_mean, s.density);
    // Each sphere carries a sixth of the weight at its static Hertz overlap.
    let load = c.mass * 9.81 / c.radii.len() as f64;
    let d0 = (3.0 * load / (4.0 * pw.e_star * r.sqrt())).powf(2.0 / 3.0);
    let id = w.add_body(
        &c,
        0,
        V3::new(0.0, 0.0, r - d0),
        UnitQuaternion::identity(),
        V3::zeros(),
    );
    w.set_omega(id, V3::new(0.0, 0.0, 50.0));
    let n = (0.01 / w.cfg.dt) as u64;
    w.run(n).unwrap();
    let w0 = w.bodies[id].omega.z;
    w.run(4 * n).unwrap();
    assert_eq!(
        w.wall_contacts().len(),
        6,
        "the rod must rest on all six spheres"
    );
    (
        (w0 - w.bodies[id].omega.z) / (4 * n) as f64 / w.cfg.dt,
        c,
        pw,
    )
}

#[test]
fn directional_torque_arm_is_the_sphere_radius_or_the_distance_to_the_body_centre() {
    // A rod spinning flat on a frictionless floor feels only the rolling torques, μr F_k a_k
    // about the vertical at each sphere k (F_k = mg/6), so it spins down at
    // μr (mg/6) Σ a_k / I_zz: with a_k = r (sphere arm), or a_k = |contact point − centre|
    // = √(x_k² + (r − δ/2)²) (body arm, the paper's package's manual), which for class C's
    // rod is 1.4 times larger on average. Tolerance 2 %: the static overlap is set from the
    // Hertz law, so the loads start equal and the normal oscillation is small.
    for arm in [RollingArm::Sphere, RollingArm::Body] {
        let (alpha, c, pw) = rod_spin_down(arm);
        let load = c.mass * 9.81 / c.radii.len() as f64;
        let r = c.radii[0];
        let d0 = (3.0 * load / (4.0 * pw.e_star * r.sqrt())).powf(2.0 / 3.0);
        let arms: f64 = c
            .offsets
            .iter()
            .map(|o| match arm {
                RollingArm::Sphere => r,
                RollingArm::Body => (o.x * o.x + (r - d0 / 2.0).powi(2)).sqrt(),
            })
            .sum();
        let exact = pw.rolling_friction * load * arms / c.inertia.z;
        assert!(
            (alpha / exact - 1.0).abs() < 0.02,
            "{arm:?}: {alpha} vs {exact} rad/s²"
        );
    }
    let (a_sphere, ..) = rod_spin_down(RollingArm::Sphere);
    let (a_body, ..) = rod_spin_down(RollingArm::Body);
    assert!(a_body > 1.3 * a_sphere, "{a_body} vs {a_sphere}");
}

/// JKR zero-load overlap of a pair with effective radius `r_eff`: the contact radius
/// a0 = (9π w R*² / 2E*)^(1/3) and δ0 = a0²/R* − √(2π w a0 / E*).
fn jkr_zero_load_overlap(pp: &PairParams, r_eff: f64) -> f64 {
    let wk = pp.work_adhesion;
    let a0 = (9.0 * std::f64::consts::PI * wk * r_eff * r_eff / (2.0 * pp.e_star)).powf(1.0 / 3.0);
    a0 * a0 / r_eff - (2.0 * std::f64::consts::PI * wk * a0 / pp.e_star).sqrt()
}

/// Spins body `id` at 100 rad/s about `axis` (a unit vector), lets 1 ms pass, and returns
/// the mean spin-down rate over the next 1 ms, rad/s²; the world must keep exactly one
/// contact (the cohesive one) throughout.
fn spin_down_about(w: &mut World, id: usize, axis: V3) -> f64 {
    w.set_omega(id, axis * 100.0);
    let n = (1e-3 / w.cfg.dt) as u64;
    w.run(n).unwrap();
    let w0 = w.bodies[id].omega.dot(&axis);
    w.run(n).unwrap();
    assert_eq!(w.n_contacts(), 1, "the cohesive contact must hold");
    (w0 - w.bodies[id].omega.dot(&axis)) / (n as f64 * w.cfg.dt)
}

/// Spin-down of a class-C rod about its own axis against a lone sphere held to the rod's
/// end by JKR cohesion at the zero-load overlap (no gravity, frictionless, the rolling
/// torque on the repulsive part, so the load is a constant 4 F_c), rad/s²; also the
/// analytic spin-down μr 4F_c a / I_xx for the arm `arm`. `rod_first` orders the bodies so
/// that the rod is the pair's first sphere or its second (the two arms of the pair code).
fn rod_end_spin_down(arm: RollingArm, rod_first: bool) -> (f64, f64) {
    let db = MaterialDb::paper();
    let class = db.class("C").unwrap();
    let s = class.solid;
    let r = class.diameter_mean / 2.0;
    let mut pp = PairParams::new(&s, &s, &coeffs(0.36, 0.0, 0.11), class.surface_energy);
    pp.rolling_load = RollingLoad::Repulsive;
    let mut cfg = Config::new(
        0.2 * rayleigh_dt(r, &s),
        V3::new(-0.02, -0.01, -0.01),
        V3::new(0.03, 0.01, 0.01),
    );
    cfg.gravity = V3::zeros();
    cfg.rolling = RollingModel::Directional;
    cfg.rolling_arm = arm;
    let mut w = World::new(cfg, 1, pp).unwrap();
    let rod = Clump::pellet(class.diameter_mean, class.length_mean, s.density);
    let x_end = rod.offsets.iter().map(|o| o.x).fold(f64::MIN, f64::max);
    let r_eff = r / 2.0;
    let d0 = jkr_zero_load_overlap(&pp, r_eff);
    let q = UnitQuaternion::identity();
    let ball = V3::new(x_end + 2.0 * r - d0, 0.0, 0.0);
    let ids = if rod_first {
        let i = w.add_body(&rod, 0, V3::zeros(), q, V3::zeros());
        (
            i,
            w.add_body(&Clump::sphere(r, s.density), 0, ball, q, V3::zeros()),
        )
    } else {
        let j = w.add_body(&Clump::sphere(r, s.density), 0, ball, q, V3::zeros());
        (w.add_body(&rod, 0, V3::zeros(), q, V3::zeros()), j)
    };
    let alpha = spin_down_about(&mut w, ids.0, V3::x());
    let a = match arm {
        RollingArm::Sphere => r,
        // The contact point sits half the overlap inside the end sphere's surface.
        RollingArm::Body => x_end + r - d0 / 2.0,
    };
    (
        alpha,
        0.11 * 4.0 * pp.pull_off_force(r_eff) * a / rod.inertia.x,
    )
}

#[test]
fn directional_torque_arm_of_a_pair_contact_reaches_from_the_body_centre() {
    // The pair-contact branch of the arm (the floor test above covers the wall branch): a
    // rod spinning about its axis against a ball on that axis feels μr F a about the axis,
    // with a = r or, on the body arm, the end sphere's offset plus r − δ/2 (2.5 times r on
    // class C's rod). Tolerance 2 %, as for the zero-load spin-down above.
    for rod_first in [true, false] {
        for arm in [RollingArm::Sphere, RollingArm::Body] {
            let (alpha, exact) = rod_end_spin_down(arm, rod_first);
            assert!(
                (alpha / exact - 1.0).abs() < 0.02,
                "{arm:?}, rod first {rod_first}: {alpha} vs {exact} rad/s²"
            );
        }
    }
}

/// Spin-down rate of sphere 0 (spinning about y) against sphere 1 (at rest) when the two
/// sit at the JKR zero-load overlap, frictionless (μ = 0: no tangential force), rad/s²;
/// also the spin rate sphere 1 picked up, rad/s.
fn cohesive_spin_down(model: RollingModel, load: RollingLoad) -> (f64, f64, PairParams) {
    let s = pellet_solid();
    let mut pp = PairParams::new(&s, &s, &coeffs(0.36, 0.0, 0.1), 0.15);
    pp.rolling_load = load;
    let mut w = world(dt(), pp, model);
    let c = Clump::sphere(R, s.density);
    let d0 = jkr_zero_load_overlap(&pp, R / 2.0);
    let q = UnitQuaternion::identity();
    let i = w.add_body(&c, 0, V3::new(-R + d0 / 2.0, 0.0, 0.0), q, V3::zeros());
    let j = w.add_body(&c, 0, V3::new(R - d0 / 2.0, 0.0, 0.0), q, V3::zeros());
    (spin_down_about(&mut w, i, V3::y()), w.bodies[j].omega.y, pp)
}

#[test]
fn rolling_load_of_a_cohesive_contact_at_zero_load() {
    // At the JKR zero-load overlap the net normal force is 0 and its repulsive Hertz part
    // 4E*a0³/(3R*) is 4 F_c (F_c = 3/2 π w R*). So the default (net) load gives no rolling
    // torque, and `repulsive` a constant one: μr 4F_c R* (cdt, on the relative spin) or
    // μr 4F_c r (directional, on the sphere's own spin), a spin-down of torque / I with
    // I = 2/5 m r². Tolerance 2 %: the pair's normal oscillation about zero load is tiny.
    let s = pellet_solid();
    let m = Clump::sphere(R, s.density).mass;
    let inertia = 0.4 * m * R * R;
    for model in [RollingModel::Cdt, RollingModel::Directional] {
        let (a_rep, spun, pp) = cohesive_spin_down(model, RollingLoad::Repulsive);
        let fc = pp.pull_off_force(R / 2.0);
        let arm = if model == RollingModel::Cdt {
            R / 2.0
        } else {
            R
        };
        let exact = 0.1 * 4.0 * fc * arm / inertia;
        assert!(
            (a_rep / exact - 1.0).abs() < 0.02,
            "{model:?}: {a_rep} vs {exact}"
        );
        // cdt's torque is equal and opposite on the partner, which spins up; the
        // directional form's acts on each sphere's own spin only.
        if model == RollingModel::Cdt {
            assert!((spun / (2e-3 * exact) - 1.0).abs() < 0.05, "{spun}");
        } else {
            assert!(spun.abs() < 1e-6 * 2e-3 * exact, "{spun}");
        }
        let (a_net, _, _) = cohesive_spin_down(model, RollingLoad::Net);
        assert!(
            a_net.abs() < 0.02 * exact,
            "{model:?} net: {a_net} vs {exact}"
        );
    }
}

#[test]
fn free_clump_conserves_angular_momentum_and_energy() {
    // Torque-free asymmetric-inertia body: L fixed in the world frame, kinetic energy
    // constant; the quaternion integrator keeps both within 1e-3 over 2000 steps.
    let s = pellet_solid();
    let pp = PairParams::new(&s, &s, &coeffs(0.36, 0.4, 0.0), 0.0);
    let mut w = world(1e-5, pp, RollingModel::None);
    let c = Clump::pellet(3.2e-3, 17e-3, s.density);
    let id = w.add_body(
        &c,
        0,
        V3::zeros(),
        UnitQuaternion::from_euler_angles(0.3, 0.2, 0.1),
        V3::zeros(),
    );
    w.set_omega(id, V3::new(30.0, 5.0, 2.0));
    let (l0, e0) = (w.bodies[id].angmom, w.kinetic_energy());
    w.run(2000).unwrap();
    let (l1, e1) = (w.bodies[id].angmom, w.kinetic_energy());
    assert!((l1 - l0).norm() < 1e-12 * l0.norm());
    assert!((e1 / e0 - 1.0).abs() < 1e-3, "{e0} {e1}");
}

/// Spheres in a closed box of walls, given random velocities.
fn gas(threads: usize, e: f64, mu: f64, n_side: usize) -> World {
    let s = pellet_solid();
    let pp = PairParams::new(&s, &s, &coeffs(e, mu, 0.0), 0.0);
    let l = n_side as f64 * 2.2 * R;
    let mut cfg = Config::new(dt(), V3::new(0.0, 0.0, 0.0), V3::new(l, l, l));
    cfg.gravity = V3::zeros();
    cfg.rolling = RollingModel::None;
    let mut w = World::new(cfg, 1, pp).unwrap();
    w.set_threads(threads).unwrap();
    w.cfg.chunk = 16;
    let p = V3::new;
    for (a, b, c, d) in [
        (p(0., 0., 0.), p(l, 0., 0.), p(l, l, 0.), p(0., l, 0.)),
        (p(0., 0., l), p(0., l, l), p(l, l, l), p(l, 0., l)),
        (p(0., 0., 0.), p(0., l, 0.), p(0., l, l), p(0., 0., l)),
        (p(l, 0., 0.), p(l, 0., l), p(l, l, l), p(l, l, 0.)),
        (p(0., 0., 0.), p(0., 0., l), p(l, 0., l), p(l, 0., 0.)),
        (p(0., l, 0.), p(l, l, 0.), p(l, l, l), p(0., l, l)),
    ] {
        w.add_mesh(Mesh::quad("box", a, b, c, d), vec![pp]);
    }
    let mut rng = Rng::new(7);
    let c = Clump::sphere(R, s.density);
    for i in 0..n_side {
        for j in 0..n_side {
            for k in 0..n_side {
                let pos = p(
                    (i as f64 + 0.5) * 2.2 * R,
                    (j as f64 + 0.5) * 2.2 * R,
                    (k as f64 + 0.5) * 2.2 * R,
                );
                let v = p(rng.normal(), rng.normal(), rng.normal()) * 0.5;
                w.add_body(&c, 0, pos, UnitQuaternion::identity(), v);
            }
        }
    }
    w
}

#[test]
fn energy_is_conserved_without_damping() {
    // e = 1, no friction, no gravity: kinetic + Hertz elastic energy is constant up to the
    // O(dt²) error of velocity Verlet at 20 % of the Rayleigh step (< 0.5 %).
    let mut w = gas(1, 1.0, 0.0, 4);
    w.prepare().unwrap();
    let e0 = w.kinetic_energy() + w.elastic_energy();
    let mut collisions = 0;
    for _ in 0..10 {
        w.run(100).unwrap();
        collisions = collisions.max(w.n_contacts());
        let e = w.kinetic_energy() + w.elastic_energy();
        assert!((e / e0 - 1.0).abs() < 5e-3, "energy drift {e} vs {e0}");
    }
    assert!(
        w.counter("contact_forces").unwrap().items > 100,
        "no collisions happened"
    );
    // With damping the same gas loses energy (the check above can fail).
    let mut d = gas(1, 0.36, 0.4, 4);
    d.prepare().unwrap();
    let e0 = d.kinetic_energy();
    d.run(1000).unwrap();
    assert!(d.kinetic_energy() < 0.9 * e0);
}

#[test]
fn serial_and_parallel_runs_are_bit_identical() {
    let mut a = gas(1, 0.36, 0.4, 4);
    let mut b = gas(2, 0.36, 0.4, 4);
    a.cfg.gravity = V3::new(0.0, 0.0, -9.81);
    b.cfg.gravity = V3::new(0.0, 0.0, -9.81);
    a.run(800).unwrap();
    b.run(800).unwrap();
    assert_eq!(b.exec.threads(), 2);
    for (x, y) in a.bodies.iter().zip(&b.bodies) {
        assert_eq!(x.pos, y.pos);
        assert_eq!(x.vel, y.vel);
        assert_eq!(x.angmom, y.angmom);
    }
    assert!(a.counter("contact_forces").unwrap().items > 0);
}

fn same_bodies(a: &World, b: &World) -> bool {
    a.bodies
        .iter()
        .zip(&b.bodies)
        .all(|(x, y)| x.pos == y.pos && x.vel == y.vel && x.angmom == y.angmom)
}

#[test]
fn runs_do_not_depend_on_how_they_are_split_into_calls() {
    // `run` fuses the end of one step with the start of the next; `step` does not.
    let mut a = gas(1, 0.36, 0.4, 3);
    let mut b = gas(1, 0.36, 0.4, 3);
    a.cfg.gravity = V3::new(0.0, 0.0, -9.81);
    b.cfg.gravity = a.cfg.gravity;
    a.run(300).unwrap();
    for _ in 0..100 {
        b.step().unwrap();
    }
    b.run(150).unwrap();
    b.run(50).unwrap();
    assert!(a.counter("contact_forces").unwrap().items > 0);
    assert!(same_bodies(&a, &b));
    // Between calls ω is that of the final angular momentum (what a snapshot, the kinetic
    // energy and a drum's sampling read), though the fused pass skips it inside a call.
    for w in [&a, &b] {
        assert!(
            w.bodies.iter().any(|x| x.omega != V3::zeros()),
            "nothing spins"
        );
        for x in &w.bodies {
            assert_eq!(x.omega, x.omega_from_angmom());
        }
    }
}

#[test]
fn snapshot_restores_contact_histories() {
    use dem::snapshot::Snapshot;
    let g = V3::new(0.0, 0.0, -9.81);
    let mut a = gas(1, 0.36, 0.4, 3);
    a.cfg.gravity = g;
    a.run(400).unwrap();
    let snap = Snapshot::of(&a);
    assert!(
        !snap.pairs.is_empty() && !snap.walls.is_empty(),
        "no contacts to restore"
    );
    // The restored world and the original both re-evaluate their forces, then continue.
    let mut b = gas(1, 0.36, 0.4, 3);
    b.cfg.gravity = g;
    snap.apply(&mut b, "test").unwrap();
    let mut c = gas(1, 0.36, 0.4, 3);
    c.cfg.gravity = g;
    let mut bare = snap.clone();
    bare.pairs.clear();
    bare.walls.clear();
    bare.apply(&mut c, "test").unwrap();
    a.prepare().unwrap();
    for w in [&mut a, &mut b, &mut c] {
        w.run(200).unwrap();
    }
    assert!(same_bodies(&a, &b), "restored run differs");
    // Without the histories the same restart differs (the check above can fail).
    assert!(!same_bodies(&a, &c));
}

/// Contact force on body `probe` of a world of class-A rods and balls at rest (no gravity,
/// fresh springs: only the normal forces act), for one `ClumpContacts` mode.
fn static_force(mode: ClumpContacts, pp: PairParams, place: &dyn Fn(&mut World)) -> Vec<V3> {
    let mut cfg = Config::new(
        dt(),
        V3::new(-0.02, -0.02, -0.02),
        V3::new(0.04, 0.02, 0.02),
    );
    cfg.gravity = V3::zeros();
    cfg.rolling = RollingModel::Cdt;
    cfg.clump_contacts = mode;
    let mut w = World::new(cfg, 1, pp).unwrap();
    place(&mut w);
    w.prepare().unwrap();
    w.bodies.iter().map(|b| b.force).collect()
}

/// Class A's pellet solid, sphere radius, six-sphere rod and surface energy.
fn class_a_rod() -> (Solid, f64, Clump, f64) {
    let db = MaterialDb::paper();
    let class = db.class("A").unwrap();
    let s = class.solid;
    let rod = Clump::pellet(class.diameter_mean, class.length_mean, s.density);
    (s, class.diameter_mean / 2.0, rod, class.surface_energy)
}

#[test]
fn shared_clump_contacts_press_two_parallel_rods_like_one_sphere_pair() {
    // Two six-sphere class-A rods side by side, every sphere of one pressed into its
    // counterpart by δ (the diagonal neighbours, 4.2 mm apart against 3.2 mm, do not
    // touch): six equal contacts. Each sphere pair alone must give the Hertz (or JKR) force
    // of one sphere pair, so `Spheres` must press with six of them and `Shared` with one,
    // to rounding (1e-9: the same formula summed in another order).
    let (s, r, rod, gamma_a) = class_a_rod();
    assert_eq!(rod.radii.len(), 6);
    for gamma in [0.0, gamma_a] {
        let pp = PairParams::new(&s, &s, &coeffs(0.36, 0.41, 0.11), gamma);
        let delta = 2e-6;
        let q = UnitQuaternion::identity();
        let place = |w: &mut World| {
            w.add_body(&rod, 0, V3::zeros(), q, V3::zeros());
            w.add_body(&rod, 0, V3::new(0.0, 2.0 * r - delta, 0.0), q, V3::zeros());
        };
        let one = pp.normal_elastic(r / 2.0, delta).0;
        for (mode, n) in [(ClumpContacts::Spheres, 6.0), (ClumpContacts::Shared, 1.0)] {
            let f = static_force(mode, pp, &place);
            assert!(
                (f[1].y / (n * one) - 1.0).abs() < 1e-9 && f[1].x.abs() < 1e-9 * one.abs(),
                "γ = {gamma}, {mode:?}: {:?} against {n} × {one}",
                f[1]
            );
            assert!((f[0] + f[1]).norm() < 1e-9 * one.abs(), "action ≠ reaction");
        }
    }
}

#[test]
fn shared_clump_contacts_weight_each_sphere_pair_by_its_overlap_within_its_body_pair() {
    // A ball pressed into the groove between spheres 0 and 1 of a rod, off-centre so that
    // its two overlaps differ, and a second ball touching the rod's far end alone. Under
    // `Shared` the groove ball feels (δ1 F1 + δ2 F2)/(δ1 + δ2) (no cohesion: e = δ), and
    // the lone ball its whole Hertz force: the shares are per body pair, not per rod.
    let (s, r, rod, _) = class_a_rod();
    let pp = PairParams::new(&s, &s, &coeffs(0.36, 0.41, 0.11), 0.0);
    let q = UnitQuaternion::identity();
    let (c0, c1) = (rod.offsets[0], rod.offsets[1]);
    let mid = (c0 + c1) / 2.0;
    let half = (c1 - c0).norm() / 2.0;
    // Height above the rod's axis at which a ball at `mid` touches both spheres, minus 4 µm.
    let h = ((2.0 * r).powi(2) - half * half).sqrt() - 4e-6;
    let groove = mid + V3::new(0.8e-6, 0.0, h);
    let end = rod.offsets[5] + V3::new(2.0 * r - 3e-6, 0.0, 0.0);
    let place = |w: &mut World| {
        w.add_body(&rod, 0, V3::zeros(), q, V3::zeros());
        w.add_body(&Clump::sphere(r, s.density), 0, groove, q, V3::zeros());
        w.add_body(&Clump::sphere(r, s.density), 0, end, q, V3::zeros());
    };
    let hertz = |c: V3, p: V3| {
        let d = p - c;
        let delta = 2.0 * r - d.norm();
        assert!(delta > 0.0);
        (delta, d.normalize() * pp.normal_elastic(r / 2.0, delta).0)
    };
    let ((d1, f1), (d2, f2)) = (hertz(c0, groove), hertz(c1, groove));
    assert!(
        d1.max(d2) > 1.1 * d1.min(d2),
        "the overlaps must differ: {d1} {d2}"
    );
    let (_, f_end) = hertz(rod.offsets[5], end);
    let spheres = static_force(ClumpContacts::Spheres, pp, &place);
    let shared = static_force(ClumpContacts::Shared, pp, &place);
    let close = |a: V3, b: V3| (a - b).norm() < 1e-9 * b.norm();
    assert!(
        close(spheres[1], f1 + f2),
        "{:?} vs {:?}",
        spheres[1],
        f1 + f2
    );
    let want = (f1 * d1 + f2 * d2) / (d1 + d2);
    assert!(close(shared[1], want), "{:?} vs {want:?}", shared[1]);
    assert!(close(shared[2], f_end) && close(spheres[2], f_end));
}

/// A box of 18 class-C rods (three layers of six, alternate layers crossed, random
/// velocities) falling onto the floor: many rod pairs touch through several sphere pairs.
fn rod_pile(threads: usize, mode: ClumpContacts) -> World {
    let db = MaterialDb::paper();
    let class = db.class("C").unwrap();
    let s = class.solid;
    let pp = PairParams::new(&s, &s, &coeffs(0.36, 0.41, 0.11), class.surface_energy);
    let rod = Clump::pellet(class.diameter_mean, class.length_mean, s.density);
    let d = class.diameter_mean;
    let l = 0.024;
    let mut cfg = Config::new(
        0.2 * rayleigh_dt(d / 2.0, &s),
        V3::new(-l, -l, -0.001),
        V3::new(l, l, 0.04),
    );
    cfg.rolling = RollingModel::Cdt;
    cfg.clump_contacts = mode;
    let mut w = World::new(cfg, 1, pp).unwrap();
    w.set_threads(threads).unwrap();
    w.cfg.chunk = 16;
    floor(&mut w, pp);
    let mut rng = Rng::new(11);
    let yaw = UnitQuaternion::from_axis_angle(&V3::z_axis(), std::f64::consts::FRAC_PI_2);
    for layer in 0..3 {
        for k in 0..6 {
            let across = (k as f64 - 2.5) * 1.02 * d;
            let z = d / 2.0 + layer as f64 * 1.02 * d;
            let (pos, q) = if layer % 2 == 0 {
                (V3::new(0.0, across, z), UnitQuaternion::identity())
            } else {
                (V3::new(across, 0.0, z), yaw)
            };
            let v = V3::new(rng.normal(), rng.normal(), rng.normal()) * 0.05;
            w.add_body(&rod, 0, pos, q, v);
        }
    }
    w
}

#[test]
fn shared_clump_contacts_run_bit_identical_in_serial_and_parallel() {
    // The shares are computed per body from that body's own rows, so the work split must
    // not change them; and they must change the run (the option acts).
    let mut a = rod_pile(1, ClumpContacts::Shared);
    let mut b = rod_pile(2, ClumpContacts::Shared);
    let mut c = rod_pile(1, ClumpContacts::Spheres);
    for w in [&mut a, &mut b, &mut c] {
        w.run(600).unwrap();
    }
    assert_eq!(b.exec.threads(), 2);
    assert!(same_bodies(&a, &b), "serial and parallel runs differ");
    assert!(!same_bodies(&a, &c), "the shared contacts changed nothing");
    // Several sphere pairs between one pair of rods (what the shares act on).
    let pairs = a.pair_contacts();
    let body = |i: u32| a.sbody[i as usize];
    let multi = pairs.iter().any(|p| {
        pairs
            .iter()
            .filter(|q| (body(q.i), body(q.j)) == (body(p.i), body(p.j)))
            .count()
            > 1
    });
    assert!(
        multi,
        "no rod pair touched through more than one sphere pair"
    );
}
