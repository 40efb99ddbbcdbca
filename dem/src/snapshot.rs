//! Saving and restoring body states (positions, orientations, velocities) and contact
//! histories (tangential springs), so that a filled and settled bed can be reused between
//! runs (the benchmark's set-up cache): a restored run continues exactly as the run that
//! wrote the snapshot would after its own `prepare`. (Bit for bit without cohesion. A
//! cohesive contact's JKR radius solve starts from the root of its step before, which a
//! snapshot does not keep: restored, its first solve starts cold, and the run agrees with
//! the continuous one to the solve's tolerance, 1e-12 of `√a`, not to the bit.)

use crate::contact::History;
use crate::world::{PairContact, WallContact, World};
use crate::{DemError, V3};
use nalgebra::{Quaternion, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// The dynamic state of every body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub time: f64,
    /// Per body: x y z, qw qx qy qz, vx vy vz, Lx Ly Lz, active (0/1).
    pub bodies: Vec<[f64; 14]>,
    /// Sphere–sphere contacts: i, j, tangential spring (x, y, z). Absent in old files.
    #[serde(default)]
    pub pairs: Vec<(u32, u32, [f64; 3])>,
    /// Sphere–wall contacts: sphere, mesh << 20 | triangle, spring.
    #[serde(default)]
    pub walls: Vec<(u32, u32, [f64; 3])>,
}

impl Snapshot {
    pub fn of(w: &World) -> Snapshot {
        Snapshot {
            time: w.time,
            bodies: w
                .bodies
                .iter()
                .map(|b| {
                    let q = b.q.quaternion();
                    [
                        b.pos.x,
                        b.pos.y,
                        b.pos.z,
                        q.w,
                        q.i,
                        q.j,
                        q.k,
                        b.vel.x,
                        b.vel.y,
                        b.vel.z,
                        b.angmom.x,
                        b.angmom.y,
                        b.angmom.z,
                        if b.active { 1.0 } else { 0.0 },
                    ]
                })
                .collect(),
            pairs: w
                .pair_contacts()
                .iter()
                .map(|c| (c.i, c.j, c.hist.shear.into()))
                .collect(),
            walls: w
                .wall_contacts()
                .iter()
                .map(|c| (c.s, c.tri, c.hist.shear.into()))
                .collect(),
        }
    }

    /// Restores into a world built with the same bodies in the same order.
    pub fn apply(&self, w: &mut World, origin: &str) -> Result<(), DemError> {
        if self.bodies.len() != w.bodies.len() {
            return Err(DemError::Snapshot {
                path: origin.into(),
                problem: format!("{} bodies, world has {}", self.bodies.len(), w.bodies.len()),
            });
        }
        for (b, s) in w.bodies.iter_mut().zip(&self.bodies) {
            b.pos = V3::new(s[0], s[1], s[2]);
            b.q = UnitQuaternion::from_quaternion(Quaternion::new(s[3], s[4], s[5], s[6]));
            b.vel = V3::new(s[7], s[8], s[9]);
            b.angmom = V3::new(s[10], s[11], s[12]);
            b.active = s[13] != 0.0;
        }
        w.time = self.time;
        w.sactive = w
            .sbody
            .iter()
            .map(|&b| w.bodies[b as usize].active)
            .collect();
        let hist = |s: &[f64; 3]| History {
            shear: V3::new(s[0], s[1], s[2]),
        };
        let pairs: Vec<PairContact> = self
            .pairs
            .iter()
            .map(|(i, j, s)| PairContact {
                i: *i,
                j: *j,
                hist: hist(s),
            })
            .collect();
        let walls: Vec<WallContact> = self
            .walls
            .iter()
            .map(|(s, tri, h)| WallContact {
                s: *s,
                tri: *tri,
                hist: hist(h),
            })
            .collect();
        w.set_contact_history(&pairs, &walls)
            .map_err(|e| DemError::Snapshot {
                path: origin.into(),
                problem: e.to_string(),
            })?;
        w.forces_ready = false;
        Ok(())
    }

    pub fn save(&self, path: &std::path::Path) -> Result<(), DemError> {
        if let Some(d) = path.parent() {
            std::fs::create_dir_all(d).map_err(|source| DemError::Write {
                path: d.display().to_string(),
                source,
            })?;
        }
        // Whole or not at all: a killed or failed write leaves no half snapshot.
        crate::rate_run::write_json(path, self)
    }

    pub fn load(path: &std::path::Path) -> Result<Snapshot, DemError> {
        crate::rate_run::read_json(path)
    }
}
