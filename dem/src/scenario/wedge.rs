//! The LIGGGHTS comparison case: 30,000 monodisperse spheres (d = 3.2 mm, class-A pellet
//! material, steel walls with E = 2G(1+ν)) in a plane wedge hopper with walls 63° from
//! horizontal over a 30 mm × 60 mm slot between flat end walls; filled on a lattice, settled
//! with the slot closed, then discharged at dt = 8.97e-6 s with Hertz–Mindlin, tangential
//! history and `cdt` rolling friction. Only the discharge steps are timed.

use crate::clump::{Clump, Rng};
use crate::contact::RollingModel;
use crate::material::MaterialDb;
use crate::mesh;
use crate::snapshot::Snapshot;
use crate::world::{Config, World};
use crate::{DemError, V3};
use nalgebra::UnitQuaternion;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Parameters of the wedge case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WedgeCase {
    pub spheres: usize,
    pub diameter: f64,
    pub slot: f64,
    pub depth: f64,
    pub wall_deg: f64,
    pub height: f64,
    pub dt: f64,
    pub settle_steps: u64,
    /// Spheres are removed (discharged) below this height.
    pub kill_z: f64,
    pub seed: u64,
}

impl Default for WedgeCase {
    fn default() -> Self {
        WedgeCase {
            spheres: 30_000,
            diameter: 3.2e-3,
            slot: 0.03,
            depth: 0.06,
            wall_deg: 63.0,
            height: 0.25,
            dt: 8.97e-6,
            settle_steps: 5000,
            kill_z: -0.005,
            seed: 1,
        }
    }
}

/// Figures of one benchmark run (the JSON keys of the issue).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchResult {
    pub spheres: usize,
    pub steps: u64,
    pub threads: usize,
    pub sphere_steps_per_s: f64,
    pub discharge_rate_kg_s: f64,
    /// Sphere-steps timed (spheres present in each interval times its steps) and the
    /// wall-clock seconds they took.
    pub sphere_steps: u64,
    pub seconds: f64,
    /// SHA-256 (first 16 hex digits) of every body's position, velocity and angular
    /// momentum bits at the end: two runs of the case agree on it exactly when their
    /// states agree bit for bit (two builds of the engine, or two thread counts, must).
    pub state_digest: String,
}

impl WedgeCase {
    fn half_top(&self) -> f64 {
        self.slot / 2.0 + self.height / self.wall_deg.to_radians().tan()
    }

    /// Lattice positions inside the wedge (cubic, spacing 1.02 d, tiny seeded jitter to
    /// break the lattice symmetry), lowest layers first.
    pub fn lattice(&self) -> Result<Vec<V3>, DemError> {
        let r = self.diameter / 2.0;
        let s = 1.02 * self.diameter;
        let mut rng = Rng::new(self.seed);
        let (sin, cot) = (
            self.wall_deg.to_radians().sin(),
            1.0 / self.wall_deg.to_radians().tan(),
        );
        let mut out = Vec::with_capacity(self.spheres);
        let ny = ((self.depth - 2.0 * r) / s).floor() as usize + 1;
        let mut k = 0;
        while out.len() < self.spheres {
            let z = r * 1.05 + k as f64 * s;
            if z > self.height - r {
                return Err(DemError::Config(format!(
                    "wedge of height {} m holds only {} of {} spheres",
                    self.height,
                    out.len(),
                    self.spheres
                )));
            }
            let xw = self.slot / 2.0 + z * cot - 1.02 * r / sin;
            let nx = (2.0 * xw / s).floor() as i64;
            for iy in 0..ny {
                for ix in 0..=nx {
                    let x = -xw + ix as f64 * s + (2.0 * xw - nx as f64 * s) / 2.0;
                    let y = r * 1.02 + iy as f64 * s;
                    if out.len() < self.spheres && y <= self.depth - r {
                        let j = 0.005 * self.diameter;
                        out.push(V3::new(
                            x + j * (rng.uniform() - 0.5),
                            y + j * (rng.uniform() - 0.5),
                            z,
                        ));
                    }
                }
            }
            k += 1;
        }
        Ok(out)
    }

    /// The world with the slot closed by the gate; returns (world, gate mesh index).
    pub fn build(&self, db: &MaterialDb) -> Result<(World, usize), DemError> {
        let class = db.class("A")?;
        let (pp, pw) = super::pellet_pairs(db, class, 1.0, 0.0);
        let x = self.half_top() + self.diameter;
        let mut cfg = Config::new(
            self.dt,
            V3::new(-x, -self.diameter, self.kill_z - self.diameter),
            V3::new(x, self.depth + self.diameter, self.height + self.diameter),
        );
        cfg.rolling = RollingModel::Cdt;
        cfg.kill_z = self.kill_z;
        let mut w = World::new(cfg, 1, pp)?;
        let (walls, gate) = mesh::wedge(self.slot, self.depth, self.wall_deg, self.height);
        w.add_mesh(walls, vec![pw]);
        let g = w.add_mesh(gate, vec![pw]);
        let c = Clump::sphere(self.diameter / 2.0, class.solid.density);
        for p in self.lattice()? {
            w.add_body(&c, 0, p, UnitQuaternion::identity(), V3::zeros());
        }
        Ok((w, g))
    }

    /// Cache key of the settled state.
    pub fn key(&self) -> String {
        use sha2::Digest;
        let text = serde_json::to_string(self).unwrap_or_default();
        let h = sha2::Sha256::digest(format!("{text}|{}", env!("CARGO_PKG_VERSION")).as_bytes());
        crate::hex(&h[..8])
    }

    /// Writes the LIGGGHTS inputs (data file with the same lattice, STL walls) into `dir`.
    pub fn export_liggghts(&self, dir: &Path) -> Result<(), DemError> {
        use std::fmt::Write;
        std::fs::create_dir_all(dir).map_err(|source| DemError::Write {
            path: dir.display().to_string(),
            source,
        })?;
        let db = MaterialDb::paper();
        let rho = db.class("A")?.solid.density;
        let pts = self.lattice()?;
        let x = self.half_top() + self.diameter;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "LIGGGHTS data: wedge lattice written by `dem bench --export-liggghts`\n"
        );
        let _ = writeln!(s, "{} atoms\n2 atom types\n", pts.len());
        let _ = writeln!(s, "{:e} {:e} xlo xhi", -x, x);
        let _ = writeln!(
            s,
            "{:e} {:e} ylo yhi",
            -self.diameter,
            self.depth + self.diameter
        );
        let _ = writeln!(
            s,
            "{:e} {:e} zlo zhi\n",
            self.kill_z,
            self.height + self.diameter
        );
        let _ = writeln!(s, "Atoms\n");
        for (i, p) in pts.iter().enumerate() {
            let _ = writeln!(
                s,
                "{} 1 {:e} {:e} {:.9e} {:.9e} {:.9e}",
                i + 1,
                self.diameter,
                rho,
                p.x,
                p.y,
                p.z
            );
        }
        let f = dir.join("wedge.data");
        std::fs::write(&f, s).map_err(|source| DemError::Write {
            path: f.display().to_string(),
            source,
        })?;
        let (walls, gate) = mesh::wedge(self.slot, self.depth, self.wall_deg, self.height);
        mesh::write_stl(&dir.join("walls.stl"), "walls", &walls.tris)?;
        mesh::write_stl(&dir.join("gate.stl"), "gate", &gate.tris)?;
        Ok(())
    }

    /// Builds, fills and settles (or loads the cached settled state), opens the slot, and
    /// times `steps` discharge steps on `threads` threads.
    pub fn bench(
        &self,
        threads: usize,
        steps: u64,
        cache: Option<&Path>,
    ) -> Result<(BenchResult, World), DemError> {
        let db = MaterialDb::paper();
        let (mut w, gate) = self.build(&db)?;
        let file: Option<PathBuf> = cache.map(|d| d.join(format!("wedge-{}.json", self.key())));
        // A settled state that does not read back (a write cut short before the writes were
        // atomic, a damaged file) is settled again and rewritten, not an error: it is a cache.
        let snapshot = match file.as_ref().filter(|f| f.exists()) {
            Some(f) => match Snapshot::load(f) {
                Ok(s) => Some((s, f)),
                Err(e) => {
                    eprintln!("ignoring the settled-state cache ({e}): settling again");
                    None
                }
            },
            None => None,
        };
        match snapshot {
            Some((s, f)) => s.apply(&mut w, &f.display().to_string())?,
            None => {
                w.set_threads(threads)?;
                // Settle in blocks, reporting the state so that "at rest" can be judged.
                let mut left = self.settle_steps;
                while left > 0 {
                    let n = left.min(2000);
                    w.run(n)?;
                    left -= n;
                    let top = w
                        .bodies
                        .iter()
                        .filter(|b| b.active)
                        .map(|b| b.pos.z)
                        .fold(f64::NEG_INFINITY, f64::max);
                    eprintln!(
                        "settle: step {} t {:.4} s  KE {:.3e} J  max speed {:.3e} m/s  contacts {}  top {:.4} m",
                        w.steps,
                        w.time,
                        w.kinetic_energy(),
                        w.max_speed(),
                        w.n_contacts(),
                        top
                    );
                }
                if let Some(f) = &file {
                    Snapshot::of(&w).save(f)?;
                }
            }
        }
        w.set_threads(threads)?;
        w.disable_mesh(gate);
        w.prepare()?;
        w.reset_counters();
        let m = w.bodies[0].mass;
        let mut samples = Vec::new();
        let every = (steps / 20).max(1);
        let t0 = Instant::now();
        let mut done = 0;
        let mut sphere_steps = 0u64;
        while done < steps {
            let n = every.min(steps - done);
            let active = w.n_active_spheres() as u64;
            w.run(n)?;
            sphere_steps += active * n;
            done += n;
            samples.push((w.time, w.n_active_spheres() as f64 * m));
        }
        let secs = t0.elapsed().as_secs_f64();
        Ok((
            BenchResult {
                spheres: self.spheres,
                steps,
                threads: w.exec.threads(),
                sphere_steps_per_s: sphere_steps as f64 / secs,
                discharge_rate_kg_s: second_half_rate(&samples),
                sphere_steps,
                seconds: secs,
                state_digest: state_digest(&w),
            },
            w,
        ))
    }
}

/// [`BenchResult::state_digest`] of a world.
pub fn state_digest(w: &World) -> String {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for b in &w.bodies {
        for v in [&b.pos, &b.vel, &b.angmom] {
            for x in v.iter() {
                h.update(x.to_bits().to_le_bytes());
            }
        }
    }
    crate::hex(&h.finalize()[..8])
}

/// Mass-loss rate over the second half of (time, mass in the hopper) samples, by a
/// least-squares line. A flat line (nothing passed) is a rate of +0: `0 − slope`, not the
/// negated slope, which is −0 there and printed as `-0.0` in `dem bench`'s JSON and text.
pub fn second_half_rate(samples: &[(f64, f64)]) -> f64 {
    let half = &samples[samples.len() / 2..];
    0.0 - slope(half)
}

/// Least-squares slope of (x, y) points (0 if fewer than 2).
pub fn slope(p: &[(f64, f64)]) -> f64 {
    let n = p.len() as f64;
    if p.len() < 2 {
        return 0.0;
    }
    let mx = p.iter().map(|q| q.0).sum::<f64>() / n;
    let my = p.iter().map(|q| q.1).sum::<f64>() / n;
    let sxy: f64 = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum();
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    if sxx > 0.0 { sxy / sxx } else { 0.0 }
}
