//! The engine's plain data sets (bodies, spheres, contacts, walls), their construction, and
//! whole-system queries (energy, momentum, discharged mass). The step itself is in
//! [`crate::pipeline`].

use crate::clump::Clump;
use crate::contact::{History, PairParams, RollingModel};
use crate::exec::Exec;
use crate::mesh::Mesh;
use crate::{DemError, V3};
use nalgebra::UnitQuaternion;

/// Fixed settings of a world.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub dt: f64,
    pub gravity: V3,
    /// Period along x: the domain is `[0, L)` and distances use the minimum image.
    pub periodic_x: Option<f64>,
    /// Box of the neighbour grid (spheres outside are clamped into the border cells).
    pub lo: V3,
    pub hi: V3,
    /// Bodies whose centre falls below this are removed (counted as discharged).
    pub kill_z: f64,
    pub rolling: RollingModel,
    /// Lever arm of the directional rolling torque (unused by the other forms).
    pub rolling_arm: crate::contact::RollingArm,
    /// How the sphere-pair contacts between two bodies add up.
    pub clump_contacts: crate::contact::ClumpContacts,
    /// Which mass sets the contacts' damping.
    pub contact_damping: crate::contact::ContactDamping,
    /// Work-split length of the parallel loops (does not change results).
    pub chunk: usize,
    /// Neighbour-list skin as a fraction of the largest sphere radius.
    pub skin_factor: f64,
}

impl Config {
    pub fn new(dt: f64, lo: V3, hi: V3) -> Self {
        Config {
            dt,
            gravity: V3::new(0.0, 0.0, -9.81),
            periodic_x: None,
            lo,
            hi,
            kill_z: f64::NEG_INFINITY,
            rolling: RollingModel::Directional,
            rolling_arm: crate::contact::RollingArm::Sphere,
            clump_contacts: crate::contact::ClumpContacts::Spheres,
            contact_damping: crate::contact::ContactDamping::Body,
            chunk: 512,
            skin_factor: 0.5,
        }
    }
}

/// One rigid body (a single sphere or a clump).
///
/// Laid out (`repr(C)`, 64-byte aligned) so that everything the step touches for a single
/// sphere lies in the first three cache lines; orientation and removal time come last.
#[derive(Debug, Clone, PartialEq)]
#[repr(C, align(64))]
pub struct Body {
    pub pos: V3,
    pub vel: V3,
    pub force: V3,
    pub torque: V3,
    /// Angular momentum, world frame.
    pub angmom: V3,
    pub omega: V3,
    /// Inverse principal inertia, body frame.
    pub inv_inertia: V3,
    pub mass: f64,
    pub n_spheres: u32,
    pub active: bool,
    pub first_sphere: u32,
    pub q: UnitQuaternion<f64>,
    /// Time the body was removed (below `kill_z`), if it was.
    pub removed_at: Option<f64>,
}

impl Body {
    /// ω = R I⁻¹ Rᵀ L.
    #[inline(always)]
    pub fn omega_from_angmom(&self) -> V3 {
        let i = self.inv_inertia;
        if i.x == i.y && i.y == i.z {
            return self.angmom * i.x;
        }
        let lb = self.q.inverse_transform_vector(&self.angmom);
        self.q.transform_vector(&lb.component_mul(&i))
    }
    /// ω at the orientation the body reaches turning `half_dt` from its own, to second
    /// order: the midpoint predictor of the rotation update. With L fixed in the world, the
    /// body-frame `L_b = Rᵀ L` turns as `dL_b/dt = L_b × ω_b` (Euler's equations without a
    /// torque), so the midpoint's ω is `R I⁻¹ (L_b + half_dt L_b × ω_b)`, `ω_b = I⁻¹ L_b`,
    /// up to O(half_dt²) (turning that body-frame ω with R rather than the midpoint's
    /// rotation changes it by O(half_dt²) too, since ω_b × ω_b = 0): a cross product more
    /// than [`Body::omega_from_angmom`] (the two rotations are shared), where the
    /// quaternion of the midpoint would take a turn and two more rotations. For an isotropic body it is [`Body::omega_from_angmom`]'s.
    #[inline(always)]
    pub fn omega_midpoint(&self, half_dt: f64) -> V3 {
        let i = self.inv_inertia;
        if i.x == i.y && i.y == i.z {
            return self.angmom * i.x;
        }
        let lb = self.q.inverse_transform_vector(&self.angmom);
        let wb = lb.component_mul(&i);
        let mid = lb + lb.cross(&wb) * half_dt;
        self.q.transform_vector(&mid.component_mul(&i))
    }
    /// L from ω (for setting initial spins).
    pub fn angmom_from_omega(&self, w: &V3) -> V3 {
        let wb = self.q.inverse_transform_vector(w);
        self.q
            .transform_vector(&wb.component_div(&self.inv_inertia))
    }
}

/// Per-step state of one sphere, derived from its body.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SphereDyn {
    /// Position (x wrapped into the period).
    pub pos: V3,
    pub vel: V3,
    pub omega: V3,
    /// World-frame offset from the body centre.
    pub off: V3,
}

/// Force and torque summed on one sphere.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    pub force: V3,
    pub torque: V3,
}

/// A persistent sphere–sphere contact (i < j).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairContact {
    pub i: u32,
    pub j: u32,
    pub hist: History,
}

/// A persistent sphere–triangle contact; `tri` = mesh index << 20 | triangle index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallContact {
    pub s: u32,
    pub tri: u32,
    pub hist: History,
}

/// Counters of one pipeline stage.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StageCounter {
    pub name: &'static str,
    pub calls: u64,
    pub seconds: f64,
    /// Stage-specific item count (pairs tested, contacts, ...), summed over calls.
    pub items: u64,
}

/// The simulated system.
#[derive(Debug)]
pub struct World {
    pub cfg: Config,
    pub exec: Exec,
    pub time: f64,
    pub steps: u64,
    pub bodies: Vec<Body>,
    // Sphere constants (SoA).
    pub local: Vec<V3>,
    pub radius: Vec<f64>,
    pub sbody: Vec<u32>,
    pub smat: Vec<u8>,
    pub smass: Vec<f64>,
    /// Sphere belongs to an active body.
    pub sactive: Vec<bool>,
    // Sphere state.
    pub sph: Vec<SphereDyn>,
    /// Contact force and torque on each sphere (from the last force evaluation).
    pub wrench: Vec<Wrench>,
    // Materials.
    pub n_mat: usize,
    pub pair: Vec<PairParams>,
    pub meshes: Vec<Mesh>,
    /// Wall pair constants per (sphere material, mesh).
    pub wall_pair: Vec<Vec<PairParams>>,
    pub counters: Vec<StageCounter>,
    pub(crate) scratch: crate::pipeline::Scratch,
    pub(crate) forces_ready: bool,
}

impl World {
    /// An empty world with `n_mat` sphere materials whose pair constants are all `default`.
    pub fn new(cfg: Config, n_mat: usize, default: PairParams) -> Result<World, DemError> {
        if !(cfg.dt > 0.0 && cfg.dt.is_finite()) {
            return Err(DemError::Config(format!(
                "time step {} must be positive",
                cfg.dt
            )));
        }
        if (0..3).any(|k| cfg.hi[k] <= cfg.lo[k]) {
            return Err(DemError::Config(format!(
                "domain lo {:?} must be below hi {:?}",
                cfg.lo, cfg.hi
            )));
        }
        if let Some(l) = cfg.periodic_x
            && (l <= 0.0 || (cfg.lo.x != 0.0 || (cfg.hi.x - l).abs() > 1e-12))
        {
            return Err(DemError::Config(format!(
                "periodic length {l} must equal the domain x range [0, {}]",
                cfg.hi.x
            )));
        }
        Ok(World {
            cfg,
            exec: Exec::Serial,
            time: 0.0,
            steps: 0,
            bodies: Vec::new(),
            local: Vec::new(),
            radius: Vec::new(),
            sbody: Vec::new(),
            smat: Vec::new(),
            smass: Vec::new(),
            sactive: Vec::new(),
            sph: Vec::new(),
            wrench: Vec::new(),
            n_mat,
            pair: vec![default; n_mat * n_mat],
            meshes: Vec::new(),
            wall_pair: Vec::new(),
            counters: Vec::new(),
            scratch: Default::default(),
            forces_ready: false,
        })
    }

    pub fn set_pair(&mut self, a: usize, b: usize, p: PairParams) {
        self.pair[a * self.n_mat + b] = p;
        self.pair[b * self.n_mat + a] = p;
    }

    /// Adds a wall with the pair constants of each sphere material against it.
    pub fn add_mesh(&mut self, m: Mesh, per_material: Vec<PairParams>) -> usize {
        assert_eq!(
            per_material.len(),
            self.n_mat,
            "one wall pair per sphere material"
        );
        self.meshes.push(m);
        self.wall_pair.push(per_material);
        self.forces_ready = false;
        self.meshes.len() - 1
    }

    /// Adds a body at `pos` with orientation `q`; returns its index.
    pub fn add_body(
        &mut self,
        c: &Clump,
        mat: u8,
        pos: V3,
        q: UnitQuaternion<f64>,
        vel: V3,
    ) -> usize {
        let first = self.radius.len() as u32;
        let bi = self.bodies.len() as u32;
        for (o, r) in c.offsets.iter().zip(&c.radii) {
            self.local.push(*o);
            self.radius.push(*r);
            self.sbody.push(bi);
            self.smat.push(mat);
            self.smass.push(c.mass);
            self.sactive.push(true);
            self.sph.push(SphereDyn::default());
            self.wrench.push(Wrench::default());
        }
        self.bodies.push(Body {
            pos,
            q,
            vel,
            angmom: V3::zeros(),
            omega: V3::zeros(),
            force: V3::zeros(),
            torque: V3::zeros(),
            mass: c.mass,
            inv_inertia: V3::new(1.0 / c.inertia.x, 1.0 / c.inertia.y, 1.0 / c.inertia.z),
            first_sphere: first,
            n_spheres: c.offsets.len() as u32,
            active: true,
            removed_at: None,
        });
        self.forces_ready = false;
        bi as usize
    }

    /// Sets a body's angular velocity.
    pub fn set_omega(&mut self, b: usize, w: V3) {
        let l = self.bodies[b].angmom_from_omega(&w);
        self.bodies[b].angmom = l;
        self.bodies[b].omega = w;
        self.forces_ready = false;
    }

    pub fn n_spheres(&self) -> usize {
        self.radius.len()
    }

    pub fn n_active_spheres(&self) -> usize {
        self.bodies
            .iter()
            .filter(|b| b.active)
            .map(|b| b.n_spheres as usize)
            .sum()
    }

    pub fn set_threads(&mut self, threads: usize) -> Result<(), DemError> {
        self.exec = Exec::with_threads(threads)?;
        Ok(())
    }

    /// Translational plus rotational kinetic energy of the active bodies.
    pub fn kinetic_energy(&self) -> f64 {
        self.bodies
            .iter()
            .filter(|b| b.active)
            .map(|b| 0.5 * b.mass * b.vel.norm_squared() + 0.5 * b.omega.dot(&b.angmom))
            .sum()
    }

    /// Gravitational potential energy (relative to z = 0).
    pub fn potential_energy(&self) -> f64 {
        self.bodies
            .iter()
            .filter(|b| b.active)
            .map(|b| -b.mass * b.pos.dot(&self.cfg.gravity))
            .sum()
    }

    /// Elastic energy stored in the sphere–sphere and wall contacts (Hertz: 2/5 F δ).
    pub fn elastic_energy(&self) -> f64 {
        let mut e = 0.0;
        for c in &self.pair_contacts() {
            let (i, j) = (c.i as usize, c.j as usize);
            let d = self.min_image(self.sph[i].pos - self.sph[j].pos).norm();
            let delta = self.radius[i] + self.radius[j] - d;
            if delta > 0.0 {
                let r_eff = self.radius[i] * self.radius[j] / (self.radius[i] + self.radius[j]);
                let p = &self.pair[self.smat[i] as usize * self.n_mat + self.smat[j] as usize];
                e += 0.4 * p.normal_elastic(r_eff, delta).0 * delta;
            }
        }
        for c in &self.wall_contacts() {
            let (m, t) = ((c.tri >> 20) as usize, (c.tri & 0xFFFFF) as usize);
            let s = c.s as usize;
            let q = self.meshes[m].current[t].closest(&self.sph[s].pos).0;
            let delta = self.radius[s] - (self.sph[s].pos - q).norm();
            if delta > 0.0 {
                let p = &self.wall_pair[m][self.smat[s] as usize];
                e += 0.4 * p.normal_elastic(self.radius[s], delta).0 * delta;
            }
        }
        e
    }

    /// Total momentum of the active bodies.
    pub fn momentum(&self) -> V3 {
        self.bodies
            .iter()
            .filter(|b| b.active)
            .map(|b| b.vel * b.mass)
            .sum()
    }

    /// Largest body speed.
    pub fn max_speed(&self) -> f64 {
        self.bodies
            .iter()
            .filter(|b| b.active)
            .map(|b| b.vel.norm())
            .fold(0.0, f64::max)
    }

    /// Minimum-image separation vector.
    #[inline]
    pub fn min_image(&self, mut d: V3) -> V3 {
        if let Some(l) = self.cfg.periodic_x {
            d.x -= l * (d.x / l).round();
        }
        d
    }

    /// Counter of a named stage.
    pub fn counter(&self, name: &str) -> Option<&StageCounter> {
        self.counters.iter().find(|c| c.name == name)
    }

    /// Removes a mesh's triangles from contact (e.g. deleting a gate); keeps indices stable.
    pub fn disable_mesh(&mut self, m: usize) {
        self.meshes[m].tris.clear();
        self.meshes[m].current.clear();
        self.forces_ready = false;
    }
}
