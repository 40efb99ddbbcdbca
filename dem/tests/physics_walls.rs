//! Fast checks of the sphere–wall contact against analytic expectations: a wall made of
//! many triangles touches a sphere once where its surface has one nearest point (a convex
//! ridge of several segments near a vertex between them, flat seams, quad diagonals, fan
//! centres, a convex apex) and twice where it has two (a concave groove, the corner of a
//! hole in a plate), each with the one-contact Hertz force; the rolling torque at a spinning
//! wall resists only the sphere's rotation relative to the wall (both rolling forms); and a
//! cohesive wall contact holds to its JKR breaking overlap with or without a neighbour-list
//! skin. Each runs in well under a second in debug builds.

mod common;

use dem::V3;
use dem::clump::Clump;
use dem::contact::{PairParams, RollingModel};
use dem::material::{MaterialDb, PairCoeffs, Solid, rayleigh_dt};
use dem::mesh::{Mesh, Spin, Triangle};
use dem::world::{Config, World};
use nalgebra::UnitQuaternion;

fn pellet_solid() -> Solid {
    MaterialDb::paper().class("A").unwrap().solid
}

/// Class A's mean sphere radius.
fn radius_a() -> f64 {
    MaterialDb::paper().class("A").unwrap().diameter_mean / 2.0
}

/// The pellet–steel pair of materials.csv (no cohesion).
fn pellet_steel() -> PairParams {
    let db = MaterialDb::paper();
    PairParams::new(&pellet_solid(), &db.steel, &db.pellet_steel, 0.0)
}

/// A world without gravity around the origin; one sphere material.
fn world(rolling: RollingModel) -> World {
    let s = pellet_solid();
    let pp = PairParams::new(&s, &s, &MaterialDb::paper().pellet_pellet, 0.0);
    let dt = 0.2 * rayleigh_dt(radius_a(), &s);
    let mut cfg = Config::new(dt, V3::new(-0.03, -0.03, -0.03), V3::new(0.03, 0.03, 0.03));
    cfg.gravity = V3::zeros();
    cfg.rolling = rolling;
    World::new(cfg, 1, pp).unwrap()
}

/// The contact force on a class-A sphere at rest at `p` from the triangles `tris`
/// (pellet–steel), after the set-up force evaluation.
fn force_at(tris: &[Triangle], p: V3) -> V3 {
    let mut w = world(RollingModel::None);
    w.add_mesh(Mesh::new("wall", tris.to_vec()), vec![pellet_steel()]);
    let c = Clump::sphere(radius_a(), pellet_solid().density);
    w.add_body(&c, 0, p, UnitQuaternion::identity(), V3::zeros());
    w.prepare().unwrap();
    w.wrench[0].force
}

/// The analytic force of one Hertz contact of a sphere at `p` with the nearest point of the
/// surface `tris` (R* = r for a wall), along the normal from that point.
fn one_contact(tris: &[Triangle], p: V3) -> V3 {
    let q = tris
        .iter()
        .map(|t| t.closest(&p).0)
        .min_by(|a, b| (p - a).norm().total_cmp(&(p - b).norm()))
        .unwrap();
    let d = (p - q).norm();
    pellet_steel().normal_elastic(radius_a(), radius_a() - d).0 * (p - q) / d
}

fn quad(a: V3, b: V3, c: V3, d: V3) -> Vec<Triangle> {
    Mesh::quad("", a, b, c, d).tris
}

/// A roof whose ridge runs along x at z = 0 through the vertices `xs` (one segment between
/// each two), flanks falling to y = ±10 mm at z = −5 mm, each flank two triangles a segment.
fn roof(xs: &[f64]) -> Vec<Triangle> {
    let p = V3::new;
    let (w, h) = (0.01, 0.005);
    let mut tris = Vec::new();
    for s in xs.windows(2) {
        let (x0, x1) = (s[0], s[1]);
        tris.extend(quad(
            p(x0, 0.0, 0.0),
            p(x1, 0.0, 0.0),
            p(x1, -w, -h),
            p(x0, -w, -h),
        ));
        tris.extend(quad(
            p(x0, 0.0, 0.0),
            p(x0, w, -h),
            p(x1, w, -h),
            p(x1, 0.0, 0.0),
        ));
    }
    tris
}

#[test]
fn a_ridge_of_segments_presses_a_sphere_with_one_contact_near_its_vertices() {
    // A convex ridge split at x = 0 into two collinear segments; a sphere pressed 5 µm into
    // it at x before the vertex. The edge contact on the segment under it is the surface's
    // nearest point; the vertex, which the other segment's triangles see as their nearest
    // point, lies on that segment's triangle: no second contact. (Counted, it raised the
    // force to 1.228 of the one contact's at x = −0.1 mm and 1.963 at −20 µm: within
    // √(2 r δ) of every interior vertex of a ridge.) Off the ridge towards a flank, beside a
    // plate's free edge near the end of its quad's diagonal, and with the ridge bent down at
    // the vertex, still one contact at the nearest point.
    let r = radius_a();
    let delta = 5e-6;
    let straight = roof(&[-0.02, 0.0, 0.02]);
    for x in [
        -1e-2, -1e-3, -1e-4, -2e-5, -1e-6, 0.0, 1e-6, 2e-5, 1e-4, 1e-3,
    ] {
        for y in [0.0f64, 3e-4, -1e-4] {
            // Pressed δ into the surface along its normal at the point (x, y) of it (on the
            // ridge, straight down).
            let n = if y == 0.0 {
                V3::z()
            } else {
                V3::new(0.0, 0.5 * y.signum(), 1.0).normalize()
            };
            let p = V3::new(x, y, -0.5 * y.abs()) + n * (r - delta);
            let (f, want) = (force_at(&straight, p), one_contact(&straight, p));
            assert!(
                (f - want).norm() < 1e-9 * want.norm(),
                "x = {x:e}, y = {y:e}: force {f:?}, one contact {want:?} (ratio {:.4})",
                f.norm() / want.norm()
            );
        }
    }
    // A tall plate y = 0 (a gate cheek: 20 mm wide, 300 mm high, two triangles split by a
    // diagonal from its lower left corner) seen from beside its free side edge x = 0, low
    // down, where the diagonal runs within a radius of the side edge: the diagonal's point
    // lies on the side edge's triangle, whose edge point is nearer. And the plate lifted
    // 10 mm (the baffle), a sphere under its lower edge near the lower corner, which the
    // other triangle sees as its nearest point. (Counted, the diagonal's point added up to
    // the side edge's force again.)
    let p = V3::new;
    let cheek = quad(
        p(0.0, 0.0, 0.0),
        p(0.0, 0.0, 0.3),
        p(0.02, 0.0, 0.3),
        p(0.02, 0.0, 0.0),
    );
    for (z, e) in [(1e-3, 0.0), (2e-4, 1e-4), (3e-3, 5e-5)] {
        let at = p(-e, ((r - delta).powi(2) - e * e).sqrt(), z);
        let (f, want) = (force_at(&cheek, at), one_contact(&cheek, at));
        assert!(
            (f - want).norm() < 1e-9 * want.norm(),
            "beside the plate's side at z = {z:e}: force {f:?}, one contact {want:?} (ratio {:.4})",
            f.norm() / want.norm()
        );
    }
    let lifted: Vec<Triangle> = cheek
        .iter()
        .map(|t| {
            let up = p(0.0, 0.0, 0.01);
            Triangle::new(t.a + up, t.b + up, t.c + up).unwrap()
        })
        .collect();
    for x in [2e-5, 1e-4] {
        let at = p(x, 0.5 * (r - delta), 0.01 - 0.75f64.sqrt() * (r - delta));
        let (f, want) = (force_at(&lifted, at), one_contact(&lifted, at));
        assert!(
            (f - want).norm() < 1e-9 * want.norm(),
            "under the lifted plate at x = {x:e}: force {f:?}, one contact {want:?} (ratio {:.4})",
            f.norm() / want.norm()
        );
    }
    // The ridge bent down by 2 % beyond the vertex.
    let bent: Vec<Triangle> = roof(&[-0.02, 0.0, 0.02])
        .into_iter()
        .map(|t| {
            let m = |v: V3| {
                if v.x > 0.0 {
                    p(v.x, v.y, v.z - 0.02 * v.x)
                } else {
                    v
                }
            };
            Triangle::new(m(t.a), m(t.b), m(t.c)).unwrap()
        })
        .collect();
    for x in [-1e-4, -2e-5, 2e-5, 1e-4] {
        let q = p(x, 0.0, -0.02 * x.max(0.0));
        let q = q + V3::z() * (r - delta);
        let (f, want) = (force_at(&bent, q), one_contact(&bent, q));
        assert!(
            (f - want).norm() < 1e-9 * want.norm(),
            "bent ridge, x = {x:e}: force {f:?}, one contact {want:?}"
        );
    }
}

#[test]
fn flat_seams_diagonals_fan_centres_and_apexes_touch_once_concave_corners_twice() {
    let (r, delta) = (radius_a(), 5e-6);
    let p = V3::new;
    // A flat floor: a fan of eight triangles round the origin inside the square |x|, |y| ≤
    // 5 mm, and a quad (two triangles and a diagonal) beside it.
    let a = 0.005;
    let ring = [
        p(a, 0.0, 0.0),
        p(a, a, 0.0),
        p(0.0, a, 0.0),
        p(-a, a, 0.0),
        p(-a, 0.0, 0.0),
        p(-a, -a, 0.0),
        p(0.0, -a, 0.0),
        p(a, -a, 0.0),
    ];
    let fan = |apex: V3| -> Vec<Triangle> {
        (0..8)
            .map(|k| Triangle::new(apex, ring[k], ring[(k + 1) % 8]).unwrap())
            .collect()
    };
    let mut flat = fan(V3::zeros());
    flat.extend(quad(
        p(a, -a, 0.0),
        p(3.0 * a, -a, 0.0),
        p(3.0 * a, a, 0.0),
        p(a, a, 0.0),
    ));
    let up = V3::z() * (r - delta);
    for (what, at) in [
        ("fan centre", p(0.0, 0.0, 0.0)),
        ("spoke to a corner", p(1e-3, 1e-3, 0.0)),
        ("spoke to a side", p(2e-3, 0.0, 0.0)),
        ("seam of fan and quad", p(a, 1e-3, 0.0)),
        ("seam's vertex", p(a, 0.0, 0.0)),
        ("quad diagonal", p(2.0 * a, 0.0, 0.0)),
        ("inside a triangle", p(2.5 * a, -0.5 * a, 0.0)),
    ] {
        let f = force_at(&flat, at + up);
        let want = pellet_steel().normal_elastic(r, delta).0;
        assert!(
            (f - V3::z() * want).norm() < 1e-9 * want,
            "{what}: force {f:?}, one contact {want:e} N along z"
        );
    }
    // A convex apex (the fan's centre raised 1 mm): a sphere just off its axis.
    let apex = fan(p(0.0, 0.0, 0.001));
    for off in [p(0.0, 0.0, 0.0), p(3e-5, 1e-5, 0.0), p(-6e-5, 4e-5, 0.0)] {
        let at = p(0.0, 0.0, 0.001) + off + up;
        let (f, want) = (force_at(&apex, at), one_contact(&apex, at));
        assert!(want.norm() > 0.1 * pellet_steel().normal_elastic(r, delta).0);
        assert!(
            (f - want).norm() < 1e-9 * want.norm(),
            "apex, off {off:?}: force {f:?}, one contact {want:?}"
        );
    }
    // A concave groove z = |y| in two segments along x: a sphere in it near the segments'
    // vertex touches both flanks, each with the Hertz force of δ along its normal.
    let mut groove = Vec::new();
    for (x0, x1) in [(-0.01, 0.0), (0.0, 0.01)] {
        groove.extend(quad(
            p(x0, 0.0, 0.0),
            p(x1, 0.0, 0.0),
            p(x1, 0.01, 0.01),
            p(x0, 0.01, 0.01),
        ));
        groove.extend(quad(
            p(x0, 0.0, 0.0),
            p(x0, -0.01, 0.01),
            p(x1, -0.01, 0.01),
            p(x1, 0.0, 0.0),
        ));
    }
    let fh = pellet_steel().normal_elastic(r, delta).0;
    for x in [-2e-5, 0.0, 1e-3] {
        let f = force_at(&groove, p(x, 0.0, 2f64.sqrt() * (r - delta)));
        assert!(
            (f - V3::z() * 2f64.sqrt() * fh).norm() < 1e-9 * fh,
            "groove at x = {x:e}: force {f:?}, two contacts {:e} N along z",
            2f64.sqrt() * fh
        );
    }
    // The corner of a hole in a plate y = 0 (a gate beside its cheek): the cheek x ≤ 0 and
    // the lifted plate x ≥ 0 above z = 0; a sphere in the hole near the corner touches the
    // cheek's edge and the plate's lower edge, two nearest points.
    let mut plate = quad(
        p(-0.01, 0.0, -0.01),
        p(-0.01, 0.0, 0.01),
        p(0.0, 0.0, 0.01),
        p(0.0, 0.0, -0.01),
    );
    plate.extend(quad(
        p(0.0, 0.0, 0.0),
        p(0.0, 0.0, 0.01),
        p(0.01, 0.0, 0.01),
        p(0.01, 0.0, 0.0),
    ));
    let (ax, bz) = (3e-4, 3.1e-4);
    let y0 = ((r - delta).powi(2) - ax * ax).sqrt();
    let at = p(ax, y0, -bz);
    let to_edges = [p(0.0, 0.0, -bz), p(ax, 0.0, 0.0)];
    let want: V3 = to_edges
        .iter()
        .map(|q| {
            let d = (at - q).norm();
            assert!(d < r);
            pellet_steel().normal_elastic(r, r - d).0 * (at - q) / d
        })
        .sum();
    let f = force_at(&plate, at);
    assert!(
        (f - want).norm() < 1e-9 * want.norm(),
        "hole's corner: force {f:?}, two contacts {want:?}"
    );
}

/// Contact torque on a class-A sphere pressed 2 µm onto a floor z = 0 that spins about an
/// x axis 50 mm above at `wall_rpm`, the sphere turning at `sphere_rpm` about the same axis
/// (and, when `with_wall`, moving with the floor's surface under it), after the set-up force
/// evaluation. Returns (torque, rolling torque's size μ_r F_n r, the sphere's and the
/// floor's ω).
fn spinning_floor(
    rolling: RollingModel,
    wall_rate: f64,
    sphere_rate: f64,
    carried: bool,
) -> (V3, f64, V3, V3) {
    let p = V3::new;
    let r = radius_a();
    let delta = 2e-6;
    let mut w = world(rolling);
    let centre = p(0.0, 0.0, 0.05);
    let mut floor = common::floor_mesh(0.03);
    if wall_rate != 0.0 {
        floor
            .set_spin(Spin {
                centre,
                axis: V3::x(),
                rate: wall_rate,
                start: 0.0,
            })
            .unwrap();
    }
    let pw = pellet_steel();
    w.add_mesh(floor, vec![pw]);
    let at = p(0.0, 0.0, r - delta);
    let vel = if carried {
        (V3::x() * wall_rate).cross(&(at - centre))
    } else {
        V3::zeros()
    };
    let c = Clump::sphere(r, pellet_solid().density);
    let id = w.add_body(&c, 0, at, UnitQuaternion::identity(), vel);
    w.set_omega(id, V3::x() * sphere_rate);
    w.prepare().unwrap();
    let fn_el = pw.normal_elastic(r, delta).0;
    (
        w.wrench[0].torque,
        pw.rolling_friction * fn_el * r,
        w.bodies[0].omega,
        w.meshes[0].omega,
    )
}

#[test]
fn rolling_torque_at_a_spinning_wall_resists_the_rotation_relative_to_it() {
    // 10 rpm, to within rounding: the rate whose round trip through the sphere's angular
    // momentum (L = ω/I⁻¹, ω = L I⁻¹) is exact, so that a sphere given the floor's rate
    // turns with it exactly (the torque has the same size for any relative ω, however
    // small: a residual of one rounding would point it anywhere).
    let mut rate = 10.0 * std::f64::consts::TAU / 60.0;
    let inv = 1.0 / Clump::sphere(radius_a(), pellet_solid().density).inertia.x;
    while (rate / inv) * inv != rate {
        rate = f64::from_bits(rate.to_bits() + 1);
    }
    assert!((rate / (std::f64::consts::TAU / 6.0) - 1.0).abs() < 1e-12);
    for rolling in [RollingModel::Cdt, RollingModel::Directional] {
        // The rolling part of the torque: the torque with the rolling form less without.
        let rolling_part = |wall: f64, sphere: f64, carried: bool| {
            let (t, m, ws, ww) = spinning_floor(rolling, wall, sphere, carried);
            let (t0, _, _, _) = spinning_floor(RollingModel::None, wall, sphere, carried);
            (t - t0, m, ws, ww)
        };
        // Carried rigidly by the spinning floor: no relative rotation, no rolling torque.
        let (t, m, ws, ww) = rolling_part(rate, rate, true);
        assert_eq!(ws, ww, "the sphere does not turn with the floor");
        assert!(m > 1e-7, "{m:e}");
        assert!(
            t.norm() < 1e-9 * m,
            "{rolling:?}: co-rotating with the floor, rolling torque {t:?} (μ_r F_n r = {m:e})"
        );
        // At rest on the spinning floor: the relative rotation is −Ω, the torque +μ_r F_n r x̂;
        // turning on a fixed floor: −μ_r F_n r x̂; at rest on a fixed floor: none.
        for (wall, sphere, sign) in [(rate, 0.0, 1.0), (0.0, rate, -1.0), (0.0, 0.0, 0.0)] {
            let (t, m, _, _) = rolling_part(wall, sphere, false);
            assert!(
                (t - V3::x() * sign * m).norm() < 1e-6 * m,
                "{rolling:?}, floor at {wall}, sphere at {sphere} rad/s: rolling torque {t:?}, \
                 want {:e} x̂",
                sign * m
            );
        }
    }
}

#[test]
fn a_cohesive_wall_contact_holds_to_its_breaking_overlap_without_a_skin() {
    // The lift-off of `jkr_wall_neck_pulls_to_the_pull_off_force_and_breaks_at_its_limit`
    // (physics.rs) with the neighbour lists' skin at 0 and at its default: the triangle of a
    // neck that holds at δ < 0 must stay a wall candidate to the breaking overlap δ_c(R)
    // (without the neck's reach in the wall candidates' cut, the skin-less contact broke at
    // δ = 0).
    let db = MaterialDb::paper();
    let s = pellet_solid();
    let r = 1.6e-3;
    let dt = 0.2 * rayleigh_dt(r, &s);
    let v = 2e-3;
    let step = v * dt;
    let heavy = Clump::sphere(r, s.density * 1e12);
    let coeffs = PairCoeffs {
        restitution: 1.0,
        friction: 0.3,
        rolling_friction: 0.0,
    };
    let pw = PairParams::new(&s, &db.steel, &coeffs, 0.15);
    let dc = pw.break_overlap(r);
    assert!(dc < -1e-7, "no neck to test: δ_c = {dc:e}");
    for skin in [0.0, 0.5] {
        let mut w = world(RollingModel::None);
        w.cfg.skin_factor = skin;
        w.add_mesh(common::floor_mesh(0.02), vec![pw]);
        let q = UnitQuaternion::identity();
        w.add_body(&heavy, 0, V3::new(0.0, 0.0, r - 1e-6), q, V3::z() * v);
        let mut last_held = f64::INFINITY;
        for _ in 0..((1e-6 - dc) / step * 1.2) as usize {
            w.step().unwrap();
            if w.wall_contacts().len() == 1 {
                last_held = r - w.bodies[0].pos.z;
            }
        }
        assert!(
            (last_held - dc).abs() <= 1.01 * step,
            "skin {skin}: held last at δ = {last_held:e}, the breaking overlap is {dc:e} \
             (step {step:e})"
        );
        assert!(w.wall_contacts().is_empty(), "skin {skin}: never broke");
    }
}
