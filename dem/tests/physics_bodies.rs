//! Fast checks of the bodies' integration and set-up: the rotation update keeps a
//! torque-free tumbling rod's energy to second order in the time step (and within a bound
//! that matters over a hopper run), and two bodies placed at one point are an error that
//! names them (not a non-finite state reported as a time-step problem). About two seconds
//! in all in debug builds.

use dem::V3;
use dem::clump::Clump;
use dem::contact::{PairParams, RollingModel};
use dem::material::{MaterialDb, Solid, rayleigh_dt};
use dem::world::{Config, World};
use nalgebra::UnitQuaternion;

fn class_a() -> (Solid, f64, f64) {
    let db = MaterialDb::paper();
    let c = db.class("A").unwrap();
    (c.solid, c.diameter_mean, c.length_mean)
}

fn world() -> World {
    let (s, d, _) = class_a();
    let pp = PairParams::new(&s, &s, &MaterialDb::paper().pellet_pellet, 0.0);
    let mut cfg = Config::new(
        0.2 * rayleigh_dt(d / 2.0, &s),
        V3::new(-0.03, -0.03, -0.03),
        V3::new(0.03, 0.03, 0.03),
    );
    cfg.gravity = V3::zeros();
    cfg.rolling = RollingModel::Cdt;
    World::new(cfg, 1, pp).unwrap()
}

#[test]
fn bodies_at_one_point_are_an_error_that_names_them() {
    // Two spheres at one point have no contact normal: the error must say so and name the
    // two bodies, at the set-up and at a run's first step alike (it used to be a NaN force
    // and "body 0 has a non-finite position or velocity (time step too large?)").
    let (s, d, l) = class_a();
    let q = UnitQuaternion::identity();
    let sphere = Clump::sphere(d / 2.0, s.density);
    let mut w = world();
    w.add_body(&sphere, 0, V3::new(0.01, 0.0, 0.0), q, V3::zeros());
    w.add_body(&sphere, 0, V3::new(0.002, 0.001, 0.0), q, V3::zeros());
    w.add_body(&sphere, 0, V3::new(0.002, 0.001, 0.0), q, V3::zeros());
    for e in [
        w.prepare().unwrap_err().to_string(),
        w.run(1).unwrap_err().to_string(),
    ] {
        assert!(
            e.contains("bodies 1 and 2") && e.contains("coincident") && !e.contains("time step"),
            "{e}"
        );
    }
    // A rod added where another lies (a duplicate of a start bed): its spheres coincide
    // with the other's. A rod's own spheres overlap (one body), and a rod beside another is
    // fine.
    let rod = Clump::pellet(d, l, s.density);
    let mut w = world();
    let p0 = V3::new(0.001, 0.002, -0.003);
    w.add_body(&rod, 0, p0, q, V3::zeros());
    w.add_body(&rod, 0, p0 + V3::new(0.0, 1.5 * d, 0.0), q, V3::zeros());
    w.prepare().unwrap();
    w.run(10).unwrap();
    w.add_body(&rod, 0, p0, q, V3::zeros());
    let e = w.run(1).unwrap_err().to_string();
    assert!(
        e.contains("bodies 0 and 2") && e.contains("coincident"),
        "{e}"
    );
}

/// Relative kinetic-energy error of a torque-free class-A rod (its six spheres meet
/// nothing) turning at body ω = (300, 30, 0) rad/s about its long and a cross axis, after
/// 0.05 s at time step `dt`.
fn tumbling_rod_energy_error(dt: f64) -> f64 {
    let (s, d, l) = class_a();
    let mut w = world();
    w.cfg.dt = dt;
    let rod = Clump::pellet(d, l, s.density);
    let id = w.add_body(
        &rod,
        0,
        V3::zeros(),
        UnitQuaternion::identity(),
        V3::zeros(),
    );
    w.set_omega(id, V3::new(300.0, 30.0, 0.0));
    let e0 = w.kinetic_energy();
    w.run((0.05 / dt).round() as u64).unwrap();
    w.kinetic_energy() / e0 - 1.0
}

#[test]
fn a_tumbling_rod_keeps_its_energy_to_second_order_in_the_time_step() {
    // A torque-free rod whose ω is not along a principal axis precesses; its kinetic energy
    // is constant. The rotation update must be second order: the error falls by at least
    // 2² = 4 per halving of dt (the midpoint rule gives 3.6e-9, 4.5e-10, 5.6e-11: a factor
    // 8). The update that turned the body by ω(L_{n+½}, q_n), the orientation at the step's
    // start, was first order: +6.8e-3, +3.4e-3, +1.7e-3. Bound: 3e-8 at the first step
    // (class A's at 20 % of its Rayleigh time, 8.9 µs). The error grows in proportion to the
    // time, so over the 1.5 s window of a hopper run, 30 times as long, the bound keeps a
    // tumbling rod within 1e-6 of its energy (measured in release: 1.1e-7; the first-order
    // update gained 0.23).
    let dts = [8.912e-6, 4.456e-6, 2.228e-6];
    let e: Vec<f64> = dts
        .iter()
        .map(|&dt| tumbling_rod_energy_error(dt))
        .collect();
    eprintln!("relative energy errors at dt = {dts:?}: {e:?}");
    assert!(e[0].abs() < 3e-8, "{e:?}");
    for k in 0..2 {
        assert!(
            e[k].abs() >= 3.5 * e[k + 1].abs(),
            "not second order: {e:?} at dt = {dts:?}"
        );
    }
}
