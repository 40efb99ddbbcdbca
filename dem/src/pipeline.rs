//! The time step as a pipeline of named stages over the plain data sets of [`World`]:
//!
//! 1. `integrate_positions`: half kick + drift of every body (velocity Verlet), quaternion
//!    update from ω by the midpoint rule, periodic wrap, and in the same pass the sphere
//!    positions and velocities from their bodies and the largest sphere displacement since
//!    the last neighbour build;
//! 2. `move_walls`: prescribed wall motion (the baffle lift, the drum's spin);
//! 3. `build_grid`: counting sort of spheres into cells no smaller than the largest sphere
//!    diameter plus the JKR reach and a skin, over the live spheres' bounding box, periodic
//!    along x; run only when a sphere has moved more than half the skin, or a wall more than
//!    half the skin, since the last build (Verlet list);
//! 4. `detect_pairs`: candidate pairs i < j within contact distance plus skin from the 27
//!    neighbouring cells, as a list of slots per sphere (CSR) that carry the tangential
//!    history; the histories of the previous list are carried over by a merge (same rule);
//!    two spheres of different bodies at one point are an error naming the bodies;
//! 5. `detect_walls`: sphere–triangle candidates within radius plus skin (plus the neck's
//!    reach of a cohesive wall pair), slots likewise;
//! 6. `contact_forces`: Hertz–Mindlin/JKR/rolling per pair slot and wall slot, history
//!    updated in place, forces summed onto the spheres (with
//!    [`ClumpContacts::Shared`], a pass over the bodies first gives each pair slot its
//!    share of the force of its body pair);
//! 7. `integrate_velocities`: sphere sums onto bodies plus gravity, second half kick, and
//!    removal of bodies below `kill_z` (non-finite states stop the run).
//!
//! Inside [`World::run`] stage 7 of one step and stage 1 of the next are one pass over the
//! bodies, counted as `kick_drift`.
//!
//! **Determinism.** Every parallel loop goes through [`crate::exec::Exec`], whose work split
//! depends only on the data. The force sums use a partition of the spheres into blocks chosen
//! at each neighbour build so that the pairs of block b only reach into blocks b .. b + 3;
//! the blocks b ≡ 0 (mod 4) run first (in parallel, each writing only its own four
//! blocks), then b ≡ 1, 2 and 3. Every sphere's force is therefore summed in one fixed
//! order whatever the thread count, and serial and parallel runs agree bit for bit.

use crate::contact::{
    ClumpContacts, ContactDamping, ContactInput, Derived, History, PairParams, RollingArm,
    RollingModel, contact_force_with,
};
use crate::mesh::{Feature, Mesh};
use crate::world::{PairContact, SphereDyn, StageCounter, WallContact, World, Wrench};
use crate::{DemError, V3};
use nalgebra::UnitQuaternion;
use std::time::Instant;

/// Names of the stages, in order (the counters use them).
pub const STAGES: [&str; 8] = [
    "integrate_positions",
    "move_walls",
    "build_grid",
    "detect_pairs",
    "detect_walls",
    "contact_forces",
    "integrate_velocities",
    "kick_drift",
];

/// What the body pass does with the forces of the step that ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Finish {
    /// Nothing (first half of a run, or sphere states only).
    Nothing,
    /// Sum the sphere forces onto the bodies only (set-up).
    Sum,
    /// Sum, second half kick, removal below `kill_z`.
    Kick,
}

/// Per-chunk result of the body pass.
#[derive(Debug, Default)]
struct PassOut {
    max_disp2: f64,
    removed: Vec<u32>,
    bad: Option<usize>,
}

/// Phases of the block loop of the force sums: block b writes blocks b .. b + PHASES − 1, and
/// the blocks of one phase (b mod PHASES) run in parallel. Four phases give blocks of about
/// a third of the partner span: on the wedge (session 19) the blocks at the bed's wide top
/// had carried 17 % and 27 % of a phase with three, and two threads could not share them
/// out (speed-up 1.74 with three phases, 1.85 with four, 1.82 with five, medians of four
/// alternations). Fixed: the summation order depends on it, never on the thread count.
const PHASES: usize = 4;

/// Bodies per work item of the body loops (fixed: does not depend on the thread count).
const BODY_CHUNK: usize = 512;

/// A wall candidate of one sphere: (slot, closest point, feature, distance).
type WallCand = (usize, V3, Feature, f64);

/// One candidate pair of the Verlet list; the first sphere i is the CSR row.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct PairSlot {
    pub(crate) j: u32,
    /// 0: not in contact at the end of the last step. Positive: in contact (a JKR neck
    /// may then persist at δ < 0), holding the `√a` of that step as the warm start of a
    /// cohesive pair's radius solve, or `∞` for none. (One `f32` for both keeps the slot
    /// at 32 bytes.)
    pub(crate) seed: f32,
    pub(crate) hist: History,
}

impl PairSlot {
    /// In contact at the end of the last step.
    #[inline(always)]
    pub(crate) fn touch(&self) -> bool {
        self.seed > 0.0
    }
}

/// One candidate sphere–triangle contact; `tri` = mesh index << 20 | triangle index.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct WallSlot {
    pub(crate) tri: u32,
    /// As [`PairSlot::seed`]: 0 when not in contact at the end of the last step, else the
    /// `√a` of a cohesive wall contact's radius solve (or `∞`); a cohesive wall contact's
    /// neck may then persist at δ < 0.
    pub(crate) seed: f32,
    pub(crate) hist: History,
}

impl WallSlot {
    /// In contact at the end of the last step.
    #[inline(always)]
    pub(crate) fn touch(&self) -> bool {
        self.seed > 0.0
    }
}

/// Re-used buffers of the pipeline: grid, Verlet lists with their histories, blocks.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    cell_of: Vec<u32>,
    cell_start: Vec<u32>,
    cell_items: Vec<u32>,
    dims: [usize; 3],
    inv_h: V3,
    reach: f64,
    /// Grid origin of the last build (the live spheres' bounding box).
    lo: V3,
    skin: f64,
    /// Pair slots of sphere i: `pslots[pstart[i]..pstart[i + 1]]`, partners ascending.
    pub(crate) pstart: Vec<u32>,
    pub(crate) pslots: Vec<PairSlot>,
    /// Wall slots of sphere i: `wslots[wstart[i]..wstart[i + 1]]`, triangles ascending.
    pub(crate) wstart: Vec<u32>,
    pub(crate) wslots: Vec<WallSlot>,
    /// Sphere blocks of the force sums (see the module notes).
    blocks: Vec<u32>,
    /// Measured seconds of each block's last force evaluation: which thread runs a block is
    /// chosen from them (never a result; see [`crate::exec::Exec::phased_blocks`]).
    block_times: Vec<f64>,
    /// First sphere of each body, plus the total (bodies own contiguous sphere runs).
    bstart: Vec<u32>,
    /// Positions at the last neighbour-list build.
    build_pos: Vec<V3>,
    /// First vertex of each mesh at the last build (walls move).
    build_mesh: Vec<Option<V3>>,
    /// Largest squared sphere displacement since the last build (from the position pass).
    max_disp2: f64,
    pub(crate) need_rebuild: bool,
    pub(crate) builds: u64,
}

/// Read-only data of the contact kernel.
struct Ctx<'a> {
    sph: &'a [SphereDyn],
    radius: &'a [f64],
    smat: &'a [u8],
    smass: &'a [f64],
    sactive: &'a [bool],
    pair: &'a [PairParams],
    pair_d: &'a [Derived],
    n_mat: usize,
    meshes: &'a [Mesh],
    /// Wall pair constants per (mesh, sphere material), and derived.
    wall_pair: &'a [(PairParams, Derived)],
    pstart: &'a [u32],
    wstart: &'a [u32],
    periodic: Option<f64>,
    rolling: RollingModel,
    rolling_arm: RollingArm,
    /// Per pair slot (global index), the share of its force a slot carries
    /// ([`ClumpContacts::Shared`]); `None`: every slot carries all of it.
    share: Option<&'a [f64]>,
    /// Per pair slot and per wall slot (global indices), the mass of its damping
    /// ([`ContactDamping::Effective`]); `None`: the body masses.
    damp_mass: Option<(&'a [f64], &'a [f64])>,
    dt: f64,
    /// Store the updated tangential springs (false in the set-up force evaluation).
    update: bool,
}

#[inline(always)]
fn min_image(periodic: Option<f64>, mut d: V3) -> V3 {
    if let Some(l) = periodic {
        // Most pairs are within half a period already: skip the rounding (a libm call on
        // baseline x86-64) for them.
        if d.x.abs() > 0.5 * l {
            d.x -= l * (d.x / l).round();
        }
    }
    d
}

/// `x` wrapped into the period `[0, l)`; inside it already, as nearly every coordinate is at
/// every step, without the floor (a libm call on baseline x86-64).
#[inline(always)]
fn wrap(x: f64, l: f64) -> f64 {
    if (0.0..l).contains(&x) {
        x
    } else {
        x - l * (x / l).floor()
    }
}

impl Ctx<'_> {
    /// The geometry of pair slot (i, `slot.j`) when the two spheres touch, or are held
    /// by a JKR neck at δ < 0 that has not broken: (i − j, distance, overlap δ, R*, pair
    /// constants' index). `None`: no contact this step.
    #[inline(always)]
    fn touching(&self, i: usize, slot: &PairSlot) -> Option<(V3, f64, f64, f64, usize)> {
        let j = slot.j as usize;
        let d = min_image(self.periodic, self.sph[i].pos - self.sph[j].pos);
        let dist2 = d.norm_squared();
        let (ri, rj) = (self.radius[i], self.radius[j]);
        let sum = ri + rj;
        let apart = dist2 >= sum * sum;
        // Apart, only a neck that held at the last step may still hold: a slot that did
        // not touch then (most candidates) is done before its pair constants are looked up.
        if (apart && !slot.touch()) || !self.sactive[j] {
            return None;
        }
        let pk = self.smat[i] as usize * self.n_mat + self.smat[j] as usize;
        let p = &self.pair[pk];
        let neck = p.work_adhesion > 0.0 && slot.touch();
        if apart && !neck {
            return None;
        }
        let dist = dist2.sqrt();
        let delta = sum - dist;
        let r_eff = ri * rj / sum;
        if delta <= 0.0 && (!neck || self.pair_d[pk].breaks(r_eff, delta)) {
            return None;
        }
        Some((d, dist, delta, r_eff, pk))
    }

    /// Per pair slot, the share of its force it carries under [`ClumpContacts::Shared`]:
    /// `e_k / Σ e` over the touching slots between the same two bodies, `e` the overlap
    /// beyond the pair's breaking overlap (δ for a pair without cohesion; 0 out of
    /// contact, where [`Ctx::pair`] gives no force whatever the share; 1 where `Σ e` is 0).
    /// All slots between bodies I < J sit in the rows of I's spheres
    /// (pairs are stored at their lower sphere, bodies own contiguous sphere runs), so
    /// each body's rows are one independent work item.
    fn shares(
        &self,
        exec: &crate::exec::Exec,
        ps: &[PairSlot],
        bstart: &[u32],
        sbody: &[u32],
    ) -> Vec<f64> {
        let nb = bstart.len().saturating_sub(1);
        exec.flat_map_chunks(nb, BODY_CHUNK, |bodies| {
            let (r0, r1) = (bstart[bodies.start] as usize, bstart[bodies.end] as usize);
            let mut out = Vec::with_capacity((self.pstart[r1] - self.pstart[r0]) as usize);
            // (partner body, Σ e) of the body being done: a handful of partners.
            let mut sums: Vec<(u32, f64)> = Vec::new();
            for b in bodies {
                let (s0, s1) = (bstart[b] as usize, bstart[b + 1] as usize);
                let first = out.len();
                sums.clear();
                for i in s0..s1 {
                    for slot in &ps[self.pstart[i] as usize..self.pstart[i + 1] as usize] {
                        let e = self
                            .touching(i, slot)
                            .map_or(0.0, |(_, _, delta, r_eff, pk)| {
                                (delta - self.pair[pk].break_overlap(r_eff)).max(0.0)
                            });
                        let jb = sbody[slot.j as usize];
                        match sums.iter_mut().find(|(k, _)| *k == jb) {
                            Some((_, t)) => *t += e,
                            None => sums.push((jb, e)),
                        }
                        out.push(e);
                    }
                }
                let mut k = first;
                for i in s0..s1 {
                    for slot in &ps[self.pstart[i] as usize..self.pstart[i + 1] as usize] {
                        let jb = sbody[slot.j as usize];
                        let t = sums.iter().find(|(b2, _)| *b2 == jb).map_or(0.0, |x| x.1);
                        // A lone contact exactly at its breaking overlap: all of its force.
                        out[k] = if t > 0.0 { out[k] / t } else { 1.0 };
                        k += 1;
                    }
                }
            }
            out
        })
    }

    /// Force on i (and torques on i and j) of one pair slot (global index `g`); updates
    /// the slot.
    #[inline(always)]
    fn pair(&self, i: usize, g: usize, slot: &mut PairSlot) -> Option<(V3, V3, V3)> {
        let Some((d, dist, delta, r_eff, pk)) = self.touching(i, slot) else {
            *slot = PairSlot {
                j: slot.j,
                ..Default::default()
            };
            return None;
        };
        let j = slot.j as usize;
        let (si, sj) = (&self.sph[i], &self.sph[j]);
        let (ri, rj) = (self.radius[i], self.radius[j]);
        let p = &self.pair[pk];
        let n = d * (1.0 / dist);
        let (cri, crj) = (ri - 0.5 * delta, rj - 0.5 * delta);
        let v_rel = (si.vel + si.omega.cross(&(-n * cri))) - (sj.vel + sj.omega.cross(&(n * crj)));
        let (mi, mj) = (self.smass[i], self.smass[j]);
        let (mut hist, mut seed) = if slot.touch() {
            (slot.hist, slot.seed)
        } else {
            (History::default(), f32::INFINITY)
        };
        let o = contact_force_with(
            p,
            &self.pair_d[pk],
            &ContactInput {
                n,
                delta,
                r_eff,
                m_eff: match self.damp_mass {
                    None => mi * mj / (mi + mj),
                    Some((pm, _)) => pm[g],
                },
                v_rel,
            },
            &mut hist,
            &mut seed,
            self.dt,
        );
        // (A slot out of contact always holds a zero spring, so skipping the store in the
        // set-up evaluation keeps new contacts at zero. The seed is only a start.)
        if self.update {
            slot.hist = hist;
        }
        slot.seed = seed;
        let f = o.force;
        let mut ti = (-n * cri).cross(&f);
        let mut tj = (n * crj).cross(&(-f));
        match self.rolling {
            RollingModel::None => {}
            RollingModel::Directional => {
                let m = p.rolling_friction * p.rolling_normal(&o, self.rolling);
                let (wi, wj) = (si.omega.norm(), sj.omega.norm());
                // Arms: the sphere radii, or the contact point's distances from the
                // bodies' centres (`off` is the sphere centre's offset from its body's).
                let (ai, aj) = match self.rolling_arm {
                    RollingArm::Sphere => (ri, rj),
                    RollingArm::Body => ((si.off - n * cri).norm(), (sj.off + n * crj).norm()),
                };
                if wi > 0.0 {
                    ti -= si.omega * (m * ai / wi);
                }
                if wj > 0.0 {
                    tj -= sj.omega * (m * aj / wj);
                }
            }
            RollingModel::Cdt => {
                let mut w = si.omega - sj.omega;
                w -= n * w.dot(&n);
                let wm = w.norm();
                if wm > 0.0 {
                    let tr =
                        w * (p.rolling_friction * p.rolling_normal(&o, self.rolling) * r_eff / wm);
                    ti -= tr;
                    tj += tr;
                }
            }
        }
        if let Some(share) = self.share {
            let w = share[g];
            return Some((f * w, ti * w, tj * w));
        }
        Some((f, ti, tj))
    }

    /// The wall slots of sphere i whose triangle it touches (or holds by a cohesive neck):
    /// (slot, closest point, feature, distance), in slot order.
    #[inline(always)]
    fn wall_candidates(&self, i: usize, slots: &[WallSlot], cand: &mut Vec<WallCand>) {
        let s = &self.sph[i];
        let r = self.radius[i];
        cand.clear();
        for (k, slot) in slots.iter().enumerate() {
            let (mi, ti) = ((slot.tri >> 20) as usize, (slot.tri & 0xFFFFF) as usize);
            let t = &self.meshes[mi].current[ti];
            let h = (s.pos - t.a).dot(&t.n);
            // Apart, only a cohesive contact that held at the last step may still hold, on
            // its neck, until its breaking overlap (as sphere pairs, [`Ctx::touching`]).
            let wp = mi * self.n_mat + self.smat[i] as usize;
            let neck = slot.touch() && self.wall_pair[wp].0.work_adhesion > 0.0;
            if h.abs() >= r && !neck {
                continue;
            }
            let (q, feat) = t.closest(&s.pos);
            let d2 = (s.pos - q).norm_squared();
            if d2 <= 0.0 {
                continue;
            }
            if d2 < r * r || (neck && !self.wall_pair[wp].1.breaks(r, r - d2.sqrt())) {
                cand.push((k, q, feat, d2.sqrt()));
            }
        }
    }

    /// True when candidate `ci` of [`Ctx::wall_candidates`] is not a contact of its own.
    #[inline(always)]
    fn wall_dropped(&self, slots: &[WallSlot], cand: &[WallCand], ci: usize) -> bool {
        let (k, q, feat, dist) = cand[ci];
        if feat == Feature::Face {
            return false;
        }
        // An edge or vertex point that lies on the plane of a face contact of the
        // same sphere is a seam of a flat or concave wall: the face contact already
        // carries it.
        let on_face = cand.iter().any(|&(kj, _, fj, _)| {
            fj == Feature::Face && {
                let tj = slots[kj].tri;
                let t = &self.meshes[(tj >> 20) as usize].current[(tj & 0xFFFFF) as usize];
                (q - t.a).dot(&t.n).abs() < 1e-9
            }
        });
        // Two triangles sharing the edge give the same point: keep the first.
        let dup = cand[..ci]
            .iter()
            .any(|c| c.2 != Feature::Face && (c.1 - q).norm_squared() < 1e-20);
        // A point that also lies on another candidate triangle whose own closest
        // point is nearer (and elsewhere) is not a closest point of the surface:
        // the vertex V between two segments A | B of a convex ridge, seen from B's
        // triangles by a sphere over A, lies on A's triangle, whose edge point is
        // nearer; so does the point of a quad's diagonal seen from beyond the
        // plate's free edge (a gate cheek's side), or a plate's corner seen from
        // under its lower edge. The nearest points of a concave corner (two faces;
        // a cheek's side and the lifted baffle's lower edge at a corner of the
        // opening) lie on no nearer triangle and stay.
        let inside = !(on_face || dup)
            && cand.iter().any(|&(kj, qj, _, dj)| {
                kj != k && dj < dist && (qj - q).norm_squared() >= 1e-20 && {
                    let tj = slots[kj].tri;
                    let t = &self.meshes[(tj >> 20) as usize].current[(tj & 0xFFFFF) as usize];
                    (t.closest(&q).0 - q).norm_squared() < 1e-18
                }
            });
        on_face || dup || inside
    }

    /// Per pair slot and per wall slot, the mass of its damping under
    /// [`ContactDamping::Effective`]: the contacts of body b with one partner (a body, or
    /// one wall mesh) share the damping of one contact of their summed stiffness and the
    /// effective mass along the normal at their stiffness-weighted mean contact point,
    /// each in proportion to its stiffness (0 for a slot out of contact). Pair slots
    /// between bodies I < J sit in the rows of I's spheres and a sphere's wall slots in
    /// its own row, so each body's rows are one independent work item.
    fn damping_masses(
        &self,
        exec: &crate::exec::Exec,
        ps: &[PairSlot],
        ws: &[WallSlot],
        bstart: &[u32],
        sbody: &[u32],
        bodies: &[crate::world::Body],
    ) -> (Vec<f64>, Vec<f64>) {
        // (r × n)ᵀ I⁻¹ (r × n) of body b, I⁻¹ in the body frame.
        let rot = |b: usize, r: V3, n: V3| {
            let u = bodies[b].q.inverse_transform_vector(&r.cross(&n));
            u.component_mul(&u).dot(&bodies[b].inv_inertia)
        };
        // A partner's sums: Σw, Σw n, Σw r_i, Σw r_j.
        #[derive(Clone, Copy)]
        struct Sum {
            key: u32,
            w: f64,
            n: V3,
            ri: V3,
            rj: V3,
        }
        let add = |sums: &mut Vec<Sum>, key: u32, w: f64, n: V3, ri: V3, rj: V3| {
            let t = match sums.iter_mut().position(|s| s.key == key) {
                Some(k) => &mut sums[k],
                None => {
                    sums.push(Sum {
                        key,
                        w: 0.0,
                        n: V3::zeros(),
                        ri: V3::zeros(),
                        rj: V3::zeros(),
                    });
                    sums.last_mut().unwrap()
                }
            };
            t.w += w;
            t.n += n * w;
            t.ri += ri * w;
            t.rj += rj * w;
        };
        // The group's effective mass (j: the partner body, `None` for a wall).
        let group_mass = |b: usize, j: Option<usize>, t: &Sum, n_one: V3| {
            let (n, ri, rj) = if t.w > 0.0 && t.n.norm_squared() > 0.0 {
                (t.n.normalize(), t.ri / t.w, t.rj / t.w)
            } else {
                (n_one, V3::zeros(), V3::zeros())
            };
            let mut inv = 1.0 / bodies[b].mass + rot(b, ri, n);
            if let Some(j) = j {
                inv += 1.0 / bodies[j].mass + rot(j, rj, n);
            }
            1.0 / inv
        };
        let nb = bstart.len().saturating_sub(1);
        let pm = exec.flat_map_chunks(nb, BODY_CHUNK, |range| {
            let (r0, r1) = (bstart[range.start] as usize, bstart[range.end] as usize);
            let mut out = Vec::with_capacity((self.pstart[r1] - self.pstart[r0]) as usize);
            let mut sums: Vec<Sum> = Vec::new();
            // Per slot: (partner body, weight, normal).
            let mut per: Vec<(u32, f64, V3)> = Vec::new();
            for b in range {
                let (s0, s1) = (bstart[b] as usize, bstart[b + 1] as usize);
                sums.clear();
                per.clear();
                for i in s0..s1 {
                    for slot in &ps[self.pstart[i] as usize..self.pstart[i + 1] as usize] {
                        let jb = sbody[slot.j as usize];
                        match self.touching(i, slot) {
                            Some((d, dist, delta, r_eff, pk)) => {
                                let j = slot.j as usize;
                                let n = d * (1.0 / dist);
                                let w = (r_eff * (delta - self.pair[pk].break_overlap(r_eff)))
                                    .max(0.0)
                                    .sqrt();
                                let ri = self.sph[i].off - n * (self.radius[i] - 0.5 * delta);
                                let rj = self.sph[j].off + n * (self.radius[j] - 0.5 * delta);
                                add(&mut sums, jb, w, n, ri, rj);
                                per.push((jb, w, n));
                            }
                            None => per.push((jb, 0.0, V3::zeros())),
                        }
                    }
                }
                for &(jb, w, n) in &per {
                    let m = match sums.iter().find(|s| s.key == jb) {
                        Some(t) if n != V3::zeros() => {
                            let m = group_mass(b, Some(jb as usize), t, n);
                            if t.w > 0.0 { m * w / t.w } else { m }
                        }
                        _ => 0.0,
                    };
                    out.push(m);
                }
            }
            out
        });
        let wm = exec.flat_map_chunks(nb, BODY_CHUNK, |range| {
            let (r0, r1) = (bstart[range.start] as usize, bstart[range.end] as usize);
            let mut out = Vec::with_capacity((self.wstart[r1] - self.wstart[r0]) as usize);
            let mut sums: Vec<Sum> = Vec::new();
            let mut per: Vec<(u32, f64, V3)> = Vec::new();
            let mut cand = Vec::new();
            for b in range {
                let (s0, s1) = (bstart[b] as usize, bstart[b + 1] as usize);
                sums.clear();
                per.clear();
                for i in s0..s1 {
                    let slots = &ws[self.wstart[i] as usize..self.wstart[i + 1] as usize];
                    let first = per.len();
                    per.extend(std::iter::repeat_n((0, 0.0, V3::zeros()), slots.len()));
                    if !self.sactive[i] {
                        continue;
                    }
                    self.wall_candidates(i, slots, &mut cand);
                    let (s, r) = (&self.sph[i], self.radius[i]);
                    for ci in 0..cand.len() {
                        if self.wall_dropped(slots, &cand, ci) {
                            continue;
                        }
                        let (k, q, _, dist) = cand[ci];
                        let mi = slots[k].tri >> 20;
                        let n = (s.pos - q) * (1.0 / dist);
                        let delta = r - dist;
                        let wp = mi as usize * self.n_mat + self.smat[i] as usize;
                        let w = (r * (delta - self.wall_pair[wp].0.break_overlap(r)))
                            .max(0.0)
                            .sqrt();
                        add(
                            &mut sums,
                            mi,
                            w,
                            n,
                            s.off - n * (r - 0.5 * delta),
                            V3::zeros(),
                        );
                        per[first + k] = (mi, w, n);
                    }
                }
                for &(mi, w, n) in &per {
                    let m = match sums.iter().find(|s| s.key == mi) {
                        Some(t) if n != V3::zeros() => {
                            let m = group_mass(b, None, t, n);
                            if t.w > 0.0 { m * w / t.w } else { m }
                        }
                        _ => 0.0,
                    };
                    out.push(m);
                }
            }
            out
        });
        (pm, wm)
    }

    /// Wall forces and torques on sphere i from its wall slots (updated); returns contacts.
    #[inline]
    fn walls(
        &self,
        i: usize,
        slots: &mut [WallSlot],
        cand: &mut Vec<WallCand>,
        f_out: &mut V3,
        t_out: &mut V3,
    ) -> u64 {
        let s = &self.sph[i];
        let r = self.radius[i];
        self.wall_candidates(i, slots, cand);
        let mut kept = 0;
        let mut next = 0;
        for k in 0..slots.len() {
            // Candidates are in slot order; slots without a candidate lose their history.
            let ci = (next < cand.len() && cand[next].0 == k).then(|| {
                next += 1;
                next - 1
            });
            let Some(ci) = ci else {
                slots[k].seed = 0.0;
                slots[k].hist = History::default();
                continue;
            };
            let (_, q, _, dist) = cand[ci];
            if self.wall_dropped(slots, cand, ci) {
                slots[k].seed = 0.0;
                slots[k].hist = History::default();
                continue;
            }
            let mi = (slots[k].tri >> 20) as usize;
            let n = (s.pos - q) * (1.0 / dist);
            let delta = r - dist;
            let (p, pd) = &self.wall_pair[mi * self.n_mat + self.smat[i] as usize];
            let cr = r - 0.5 * delta;
            let v_rel = s.vel + s.omega.cross(&(-n * cr)) - self.meshes[mi].velocity_at(&q);
            let (mut hist, mut seed) = if slots[k].touch() {
                (slots[k].hist, slots[k].seed)
            } else {
                (History::default(), f32::INFINITY)
            };
            let o = contact_force_with(
                p,
                pd,
                &ContactInput {
                    n,
                    delta,
                    r_eff: r,
                    m_eff: match self.damp_mass {
                        None => self.smass[i],
                        Some((_, wm)) => wm[self.wstart[i] as usize + k],
                    },
                    v_rel,
                },
                &mut hist,
                &mut seed,
                self.dt,
            );
            if self.update {
                slots[k].hist = hist;
            }
            slots[k].seed = seed;
            let mut t = (-n * cr).cross(&o.force);
            // Both forms resist the sphere's rotation relative to the wall: a sphere turning
            // rigidly with a spinning wall (the drum) rolls on it no more than a sphere at
            // rest on a fixed wall (whose ω is zero: there the relative ω is the sphere's).
            let rel = s.omega - self.meshes[mi].omega;
            let w = match self.rolling {
                RollingModel::None => V3::zeros(),
                RollingModel::Directional => rel,
                RollingModel::Cdt => rel - n * rel.dot(&n),
            };
            let wm = w.norm();
            if wm > 0.0 {
                let arm = match (self.rolling, self.rolling_arm) {
                    (RollingModel::Directional, RollingArm::Body) => (s.off - n * cr).norm(),
                    _ => r,
                };
                t -= w * (p.rolling_friction * p.rolling_normal(&o, self.rolling) * arm / wm);
            }
            *f_out += o.force;
            *t_out += t;
            kept += 1;
        }
        kept
    }

    /// All contacts of the spheres of block `b` = `[s0, s1)`; `acc` covers spheres
    /// `[s0, s0 + acc.len())`, `ps`/`ws` are the block's slots. Returns contacts kept.
    fn block(
        &self,
        s0: usize,
        s1: usize,
        first: bool,
        acc: &mut [Wrench],
        ps: &mut [PairSlot],
        ws: &mut [WallSlot],
    ) -> u64 {
        if first {
            acc.iter_mut().for_each(|a| *a = Wrench::default());
        }
        let (p0, w0) = (self.pstart[s0] as usize, self.wstart[s0] as usize);
        let mut cand = Vec::new();
        let mut live = 0;
        for i in s0..s1 {
            let pr = self.pstart[i] as usize - p0..self.pstart[i + 1] as usize - p0;
            let wr = self.wstart[i] as usize - w0..self.wstart[i + 1] as usize - w0;
            if !self.sactive[i] {
                for s in &mut ps[pr] {
                    *s = PairSlot {
                        j: s.j,
                        ..Default::default()
                    };
                }
                for s in &mut ws[wr] {
                    *s = WallSlot {
                        tri: s.tri,
                        ..Default::default()
                    };
                }
                continue;
            }
            let (mut fi, mut ti) = (V3::zeros(), V3::zeros());
            let g0 = p0 + pr.start;
            for (k, slot) in ps[pr].iter_mut().enumerate() {
                if let Some((f, t_i, t_j)) = self.pair(i, g0 + k, slot) {
                    fi += f;
                    ti += t_i;
                    let a = &mut acc[slot.j as usize - s0];
                    a.force -= f;
                    a.torque += t_j;
                    live += 1;
                }
            }
            if !wr.is_empty() {
                live += self.walls(i, &mut ws[wr], &mut cand, &mut fi, &mut ti);
            }
            let a = &mut acc[i - s0];
            a.force += fi;
            a.torque += ti;
        }
        live
    }
}

impl World {
    fn timed<R, F: FnOnce(&mut World) -> (u64, R)>(&mut self, k: usize, f: F) -> R {
        if self.counters.len() != STAGES.len() {
            self.counters = STAGES
                .iter()
                .map(|n| StageCounter {
                    name: n,
                    ..Default::default()
                })
                .collect();
        }
        let t0 = Instant::now();
        let (items, r) = f(self);
        let c = &mut self.counters[k];
        c.calls += 1;
        c.seconds += t0.elapsed().as_secs_f64();
        c.items += items;
        r
    }

    /// Resets the stage counters.
    pub fn reset_counters(&mut self) {
        self.counters.clear();
    }

    /// Advances `n` steps. Between two steps of one call the second half kick of a step and
    /// the first half kick and drift of the next run in one pass over the bodies (the same
    /// operations in the same order as separate steps, so results do not depend on how a run
    /// is split into calls). After an [`DemError::Unstable`] error the state is not
    /// meaningful.
    pub fn run(&mut self, n: u64) -> Result<(), DemError> {
        if n == 0 {
            return Ok(());
        }
        let exec = self.exec.clone();
        exec.install(|| self.run_steps(n))
    }

    /// The step loop of [`World::run`] (`n` > 0), run on a pool thread.
    fn run_steps(&mut self, n: u64) -> Result<(), DemError> {
        if !self.forces_ready {
            self.prepare()?;
        }
        self.timed(0, |w| {
            w.body_pass(Finish::Nothing, true);
            (w.bodies.len() as u64, ())
        });
        for k in 0..n {
            self.time += self.cfg.dt;
            self.timed(1, |w| {
                let t = w.time;
                w.meshes.iter_mut().for_each(|m| m.update(t));
                (w.meshes.len() as u64, ())
            });
            self.forces(true)?;
            let last = k + 1 == n;
            let bad = self.timed(if last { 6 } else { 7 }, |w| {
                (w.bodies.len() as u64, w.body_pass(Finish::Kick, !last))
            });
            self.steps += 1;
            if let Some(b) = bad {
                return Err(DemError::Unstable {
                    step: self.steps,
                    problem: format!(
                        "body {b} has a non-finite position or velocity (time step too large?)"
                    ),
                });
            }
        }
        Ok(())
    }

    /// One time step.
    pub fn step(&mut self) -> Result<(), DemError> {
        self.run(1)
    }

    /// Computes sphere states and forces for the current positions (before the first step,
    /// and after any change to the bodies or walls). Like LIGGGHTS's set-up, this force
    /// evaluation does not advance the tangential springs.
    pub fn prepare(&mut self) -> Result<(), DemError> {
        let mut bstart = Vec::with_capacity(self.bodies.len() + 1);
        let mut next = 0u32;
        for (k, b) in self.bodies.iter().enumerate() {
            if b.first_sphere != next {
                return Err(DemError::Config(format!(
                    "body {k} starts at sphere {} but its spheres must follow body {} (at {next})",
                    b.first_sphere,
                    k.saturating_sub(1)
                )));
            }
            bstart.push(next);
            next += b.n_spheres;
        }
        if next as usize != self.radius.len() {
            return Err(DemError::Config(format!(
                "bodies own {next} spheres, the world has {}",
                self.radius.len()
            )));
        }
        bstart.push(next);
        self.scratch.bstart = bstart;
        self.sactive = self
            .sbody
            .iter()
            .map(|&b| self.bodies[b as usize].active)
            .collect();
        self.wrench.resize(self.radius.len(), Wrench::default());
        let t = self.time;
        self.meshes.iter_mut().for_each(|m| m.update(t));
        for b in &mut self.bodies {
            b.omega = b.omega_from_angmom();
        }
        self.body_pass(Finish::Nothing, false);
        self.scratch.need_rebuild = true;
        self.forces(false)?;
        self.body_pass(Finish::Sum, false);
        self.forces_ready = true;
        Ok(())
    }

    /// True when some sphere or wall has moved more than half the skin since the last build.
    fn needs_rebuild(&self) -> bool {
        let s = &self.scratch;
        if s.need_rebuild || s.build_pos.len() != self.sph.len() {
            return true;
        }
        let lim = 0.25 * s.skin * s.skin;
        if s.max_disp2 > lim {
            return true;
        }
        self.meshes
            .iter()
            .zip(&s.build_mesh)
            .any(|(m, b)| match (m.probe(), b) {
                (Some(t), Some(a)) => (t - a).norm_squared() > lim,
                (None, None) => false,
                _ => true,
            })
            || s.build_mesh.len() != self.meshes.len()
    }

    fn forces(&mut self, update: bool) -> Result<(), DemError> {
        if self.needs_rebuild() {
            self.timed(2, |w| match w.build_grid() {
                Ok(n) => (n, Ok(())),
                Err(e) => (0, Err(e)),
            })?;
            let same = self.timed(3, |w| w.detect_pairs());
            if let Some((i, j)) = same {
                let (bi, bj) = (self.sbody[i], self.sbody[j]);
                let p = self.sph[i].pos;
                return Err(DemError::Config(format!(
                    "bodies {bi} and {bj} have coincident sphere centres (spheres {i} and {j}, \
                     both at ({:.6e}, {:.6e}, {:.6e}) m): a contact between them has no \
                     normal; two bodies were placed at the same point (a start bed or a fill \
                     with a duplicate pellet?)",
                    p.x, p.y, p.z
                )));
            }
            self.timed(4, |w| (w.detect_walls(), ()));
            self.make_blocks();
            let s = &mut self.scratch;
            s.build_pos.clear();
            s.build_pos.extend(self.sph.iter().map(|x| x.pos));
            s.build_mesh = self.meshes.iter().map(|m| m.probe()).collect();
            s.max_disp2 = 0.0;
            s.need_rebuild = false;
            s.builds += 1;
        }
        self.timed(5, |w| (w.contact_forces(update), ()));
        Ok(())
    }

    /// The pass over the bodies. First (`finish`) the sphere sums onto the bodies plus
    /// gravity, the second half kick and the removal of bodies below `kill_z`; then (when
    /// `start`) the next step's half kick and drift; then, unless only the sums were asked
    /// for, the sphere states from their bodies and the largest displacement since the last
    /// neighbour build. Returns the first body with a non-finite state.
    fn body_pass(&mut self, finish: Finish, start: bool) -> Option<usize> {
        let g = self.cfg.gravity;
        let dt = self.cfg.dt;
        let kill_z = self.cfg.kill_z;
        let time = self.time;
        let per = self.cfg.periodic_x;
        let spheres = finish != Finish::Sum;
        let (acc, local, build) = (&self.wrench, &self.local, &self.scratch.build_pos);
        let check = build.len() == local.len();
        let out = self.exec.for_runs(
            BODY_CHUNK,
            &mut self.bodies,
            &self.scratch.bstart,
            &mut self.sph,
            |bodies, s0, sph| {
                let mut r = PassOut::default();
                let mut k = 0;
                for (q, b) in bodies.iter_mut().enumerate() {
                    let n = b.n_spheres as usize;
                    let sp = &mut sph[k..k + n];
                    let ac = &acc[s0 + k..s0 + k + n];
                    if finish != Finish::Nothing {
                        if n == 1 {
                            // Offset zero: no lever arm.
                            b.force = b.mass * g + ac[0].force;
                            b.torque = ac[0].torque;
                        } else {
                            let mut f = b.mass * g;
                            let mut t = V3::zeros();
                            for (s, a) in sp.iter().zip(ac) {
                                f += a.force;
                                t += s.off.cross(&a.force) + a.torque;
                            }
                            b.force = f;
                            b.torque = t;
                        }
                        if finish == Finish::Kick && b.active {
                            b.vel += b.force * (0.5 * dt / b.mass);
                            b.angmom += b.torque * (0.5 * dt);
                            // A step that starts in this pass sets ω again from the next
                            // half kick's L before anything reads it.
                            if !start {
                                b.omega = b.omega_from_angmom();
                            }
                            if !(b.pos.x.is_finite()
                                && b.pos.y.is_finite()
                                && b.pos.z.is_finite()
                                && b.vel.norm_squared().is_finite())
                            {
                                r.bad.get_or_insert(q);
                            } else if b.pos.z < kill_z {
                                r.removed.push(q as u32);
                                b.active = false;
                                b.removed_at = Some(time);
                                b.vel = V3::zeros();
                                b.angmom = V3::zeros();
                                b.omega = V3::zeros();
                            }
                        }
                    }
                    if start && b.active {
                        b.vel += b.force * (0.5 * dt / b.mass);
                        b.angmom += b.torque * (0.5 * dt);
                        // The rotation's midpoint rule: ω_{n+½} is the ω of L_{n+½} at the
                        // midpoint orientation q_{n+½} (to second order,
                        // [`crate::world::Body::omega_midpoint`]), and the body turns by it
                        // for the whole step, q_{n+1} = exp(ω_{n+½} dt) q_n. (Turning by the
                        // ω at q_n, the step's start, was first order: a torque-free rod
                        // tumbling at 300 rad/s gained 0.23 of its energy in 1.5 s.)
                        b.omega = b.omega_midpoint(0.5 * dt);
                        b.pos += b.vel * dt;
                        if let Some(l) = per {
                            b.pos.x = wrap(b.pos.x, l);
                        }
                        // A single sphere's orientation never enters a force: skip it. The
                        // body turns by its midpoint ω for the whole step.
                        let w = b.omega * dt;
                        if n > 1 && w.norm_squared() > 0.0 {
                            b.q = UnitQuaternion::from_scaled_axis(w) * b.q;
                            b.q.renormalize_fast();
                        }
                    }
                    if spheres {
                        if n == 1 {
                            let mut pos = b.pos;
                            if let Some(l) = per {
                                pos.x = wrap(pos.x, l);
                            }
                            sp[0] = SphereDyn {
                                pos,
                                vel: b.vel,
                                omega: b.omega,
                                off: V3::zeros(),
                            };
                        } else {
                            // One matrix per body: a mat-vec per sphere is half the
                            // flops of a quaternion rotation.
                            let rm = b.q.to_rotation_matrix();
                            for (m, s) in sp.iter_mut().enumerate() {
                                let off = rm * local[s0 + k + m];
                                let mut pos = b.pos + off;
                                if let Some(l) = per {
                                    pos.x = wrap(pos.x, l);
                                }
                                *s = SphereDyn {
                                    pos,
                                    vel: b.vel + b.omega.cross(&off),
                                    omega: b.omega,
                                    off,
                                };
                            }
                        }
                        if check && b.active {
                            for (m, s) in sp.iter().enumerate() {
                                let d2 = min_image(per, s.pos - build[s0 + k + m]).norm_squared();
                                r.max_disp2 = r.max_disp2.max(d2);
                            }
                        }
                    }
                    k += n;
                }
                r
            },
        );
        let mut bad = None;
        if spheres {
            self.scratch.max_disp2 = 0.0;
        }
        for (c, r) in out.into_iter().enumerate() {
            for q in r.removed {
                let b = &self.bodies[c * BODY_CHUNK + q as usize];
                let a = b.first_sphere as usize;
                self.sactive[a..a + b.n_spheres as usize]
                    .iter_mut()
                    .for_each(|x| *x = false);
            }
            if bad.is_none() {
                bad = r.bad.map(|q| c * BODY_CHUNK + q);
            }
            self.scratch.max_disp2 = self.scratch.max_disp2.max(r.max_disp2);
        }
        bad
    }

    fn build_grid(&mut self) -> Result<u64, DemError> {
        let rmax = self.radius.iter().cloned().fold(0.0, f64::max);
        let mut reach: f64 = 0.0;
        for p in &self.pair {
            // Largest JKR neck: evaluated at the largest reduced radius rmax/2.
            reach = reach.max(-p.break_overlap(rmax / 2.0));
        }
        let skin = self.cfg.skin_factor * rmax;
        let h_min = 2.0 * rmax + reach + skin;
        // The grid covers the live spheres' bounding box (inside the configured box).
        let (mut lo, mut hi) = (self.cfg.hi, self.cfg.lo);
        for (i, s) in self.sph.iter().enumerate() {
            if self.sactive[i] {
                lo = lo.inf(&s.pos);
                hi = hi.sup(&s.pos);
            }
        }
        lo = lo.sup(&self.cfg.lo);
        hi = hi.inf(&self.cfg.hi);
        if let Some(l) = self.cfg.periodic_x {
            lo.x = 0.0;
            hi.x = l;
        }
        for k in 0..3 {
            if hi[k] <= lo[k] {
                hi[k] = lo[k] + h_min;
            }
        }
        let span = hi - lo;
        let mut dims = [1usize; 3];
        let mut inv_h = V3::zeros();
        for k in 0..3 {
            dims[k] = ((span[k] / h_min).floor() as usize).clamp(1, 1 << 10);
            inv_h[k] = dims[k] as f64 / span[k];
        }
        if self.cfg.periodic_x.is_some() && dims[0] < 3 {
            return Err(DemError::Config(format!(
                "periodic length {:.4} m holds fewer than 3 grid cells of {:.4} m",
                span.x, h_min
            )));
        }
        let nc = dims[0] * dims[1] * dims[2];
        let s = &mut self.scratch;
        s.dims = dims;
        s.inv_h = inv_h;
        s.reach = reach + skin;
        s.skin = skin;
        s.lo = lo;
        let n = self.radius.len();
        s.cell_of.clear();
        s.cell_start.clear();
        s.cell_start.resize(nc + 1, 0);
        for i in 0..n {
            if !self.sactive[i] {
                s.cell_of.push(u32::MAX);
                continue;
            }
            let p = self.sph[i].pos - lo;
            let mut c = [0usize; 3];
            for k in 0..3 {
                c[k] = ((p[k] * inv_h[k]).floor().max(0.0) as usize).min(dims[k] - 1);
            }
            let id = (c[2] * dims[1] + c[1]) * dims[0] + c[0];
            s.cell_of.push(id as u32);
            s.cell_start[id + 1] += 1;
        }
        for c in 0..nc {
            s.cell_start[c + 1] += s.cell_start[c];
        }
        s.cell_items.clear();
        s.cell_items.resize(s.cell_start[nc] as usize, 0);
        let mut fill = s.cell_start.clone();
        for i in 0..n {
            let c = s.cell_of[i];
            if c != u32::MAX {
                s.cell_items[fill[c as usize] as usize] = i as u32;
                fill[c as usize] += 1;
            }
        }
        Ok(n as u64)
    }

    /// New pair slots from the grid, with the histories of the previous slots carried over.
    /// Two spheres of different bodies at the same point have no contact normal (the kernel
    /// would divide by their distance): the first such pair (i, j) is returned with the count
    /// (found here, once per build, so the force kernel tests nothing per contact).
    fn detect_pairs(&mut self) -> (u64, Option<(usize, usize)>) {
        let s = &self.scratch;
        let (sph, radius, sbody) = (&self.sph, &self.radius, &self.sbody);
        let dims = s.dims;
        let periodic = self.cfg.periodic_x;
        let reach = s.reach;
        let n = self.radius.len();
        let (old_start, old) = (&s.pstart, &s.pslots);
        let have_old = old_start.len() == n + 1;
        let parts = self.exec.map_chunks(n, self.cfg.chunk, |range| {
            let mut counts = Vec::with_capacity(range.len());
            let mut out = Vec::new();
            let mut mine: Vec<u32> = Vec::new();
            let mut same: Option<(usize, usize)> = None;
            for i in range {
                let ci = s.cell_of[i];
                if ci == u32::MAX {
                    counts.push(0u32);
                    continue;
                }
                let ci = ci as usize;
                let cx = ci % dims[0];
                let cy = (ci / dims[0]) % dims[1];
                let cz = ci / (dims[0] * dims[1]);
                let (pi, ri, bi) = (sph[i].pos, radius[i], sbody[i]);
                mine.clear();
                let xs: [usize; 3];
                let nx: usize;
                if periodic.is_some() {
                    xs = [(cx + dims[0] - 1) % dims[0], cx, (cx + 1) % dims[0]];
                    nx = 3;
                } else {
                    let lo = cx.saturating_sub(1);
                    let hi = (cx + 1).min(dims[0] - 1);
                    xs = [lo, lo + 1, lo + 2];
                    nx = hi - lo + 1;
                }
                for z in cz.saturating_sub(1)..=(cz + 1).min(dims[2] - 1) {
                    for y in cy.saturating_sub(1)..=(cy + 1).min(dims[1] - 1) {
                        for &x in &xs[..nx] {
                            let c = (z * dims[1] + y) * dims[0] + x;
                            let (a, b) = (s.cell_start[c] as usize, s.cell_start[c + 1] as usize);
                            for &j in &s.cell_items[a..b] {
                                if j as usize <= i || sbody[j as usize] == bi {
                                    continue;
                                }
                                let d = min_image(periodic, pi - sph[j as usize].pos);
                                let cut = ri + radius[j as usize] + reach;
                                let d2 = d.norm_squared();
                                if d2 < cut * cut {
                                    if d2 == 0.0 && same.is_none_or(|p| (i, j as usize) < p) {
                                        same = Some((i, j as usize));
                                    }
                                    mine.push(j);
                                }
                            }
                        }
                    }
                }
                mine.sort_unstable();
                // Carry the histories: both lists are sorted by partner.
                let prev: &[PairSlot] = if have_old {
                    &old[old_start[i] as usize..old_start[i + 1] as usize]
                } else {
                    &[]
                };
                let mut k = 0;
                for &j in &mine {
                    while k < prev.len() && prev[k].j < j {
                        k += 1;
                    }
                    out.push(if k < prev.len() && prev[k].j == j {
                        prev[k]
                    } else {
                        PairSlot {
                            j,
                            ..Default::default()
                        }
                    });
                }
                counts.push(mine.len() as u32);
            }
            ((counts, out), same)
        });
        let same = parts.iter().find_map(|p| p.1);
        let (start, slots) = concat_csr(n, parts.into_iter().map(|p| p.0).collect());
        let s = &mut self.scratch;
        s.pstart = start;
        s.pslots = slots;
        (s.pslots.len() as u64, same)
    }

    /// New wall slots (triangles within radius plus skin, plus the breaking distance of a
    /// cohesive wall pair's neck), histories carried over.
    fn detect_walls(&mut self) -> u64 {
        let s = &self.scratch;
        let n = self.radius.len();
        let skin = s.skin;
        let (old_start, old) = (&s.wstart, &s.wslots);
        let have_old = old_start.len() == n + 1;
        let (sph, radius, sactive, meshes) = (&self.sph, &self.radius, &self.sactive, &self.meshes);
        let (smat, wall_pair) = (&self.smat, &self.wall_pair);
        let parts = self.exec.map_chunks(n, self.cfg.chunk, |range| {
            let mut counts = Vec::with_capacity(range.len());
            let mut out = Vec::new();
            for i in range {
                let before = out.len();
                if sactive[i] {
                    let p = sph[i].pos;
                    let prev: &[WallSlot] = if have_old {
                        &old[old_start[i] as usize..old_start[i + 1] as usize]
                    } else {
                        &[]
                    };
                    let mut k = 0;
                    for (mi, m) in meshes.iter().enumerate() {
                        // A cohesive wall contact holds on its neck out to δ_c(R* = r) < 0
                        // (`Ctx::walls`): its triangle must stay a candidate that far even
                        // without a skin. (Without wall cohesion the reach is 0.)
                        let wp = &wall_pair[mi][smat[i] as usize];
                        let cut = if wp.work_adhesion > 0.0 {
                            radius[i] + skin - wp.break_overlap(radius[i])
                        } else {
                            radius[i] + skin
                        };
                        for (ti, t) in m.current.iter().enumerate() {
                            if (p - t.a).dot(&t.n).abs() >= cut
                                || (p - t.closest(&p).0).norm_squared() >= cut * cut
                            {
                                continue;
                            }
                            let tri = ((mi as u32) << 20) | ti as u32;
                            while k < prev.len() && prev[k].tri < tri {
                                k += 1;
                            }
                            out.push(if k < prev.len() && prev[k].tri == tri {
                                prev[k]
                            } else {
                                WallSlot {
                                    tri,
                                    ..Default::default()
                                }
                            });
                        }
                    }
                }
                counts.push((out.len() - before) as u32);
            }
            (counts, out)
        });
        let (start, slots) = concat_csr(n, parts);
        let s = &mut self.scratch;
        s.wstart = start;
        s.wslots = slots;
        s.wslots.len() as u64
    }

    /// Sphere blocks such that the pairs of block b reach only into blocks b .. b + PHASES − 1:
    /// boundary t lies beyond every partner of the spheres before boundary t − PHASES + 1.
    fn make_blocks(&mut self) {
        let n = self.radius.len();
        let s = &mut self.scratch;
        let min_len = (n / 64).clamp(8, 256);
        // `far`: one past the largest partner of the spheres before i; `fars[t]`: its value
        // at boundary t.
        let mut blocks = vec![0u32];
        let mut fars = vec![0usize];
        let mut far = 0usize;
        let mut next = min_len.min(n);
        for i in 0..n {
            if i == next {
                blocks.push(i as u32);
                fars.push(far);
                let t = blocks.len() - 1;
                let need = (t + 2).checked_sub(PHASES).map_or(0, |k| fars[k]);
                next = (i + min_len).max(need).min(n);
            }
            let (a, b) = (s.pstart[i] as usize, s.pstart[i + 1] as usize);
            if b > a {
                far = far.max(s.pslots[b - 1].j as usize + 1);
            }
        }
        if n > 0 {
            blocks.push(n as u32);
        }
        s.blocks = blocks;
    }

    fn contact_forces(&mut self, update: bool) -> u64 {
        let mut acc = std::mem::take(&mut self.wrench);
        acc.resize(self.radius.len(), Wrench::default());
        let mut ps = std::mem::take(&mut self.scratch.pslots);
        let mut ws = std::mem::take(&mut self.scratch.wslots);
        let mut bt = std::mem::take(&mut self.scratch.block_times);
        let s = &self.scratch;
        let pair_d: Vec<Derived> = self.pair.iter().map(|p| p.derived()).collect();
        // Wall pairs carry the cohesion their constants give (none unless a case sets a
        // pellet–steel surface energy: the paper gives none for that pair).
        let wall_pair: Vec<(PairParams, Derived)> = self
            .wall_pair
            .iter()
            .flat_map(|per_mat| per_mat.iter())
            .map(|p| (*p, p.derived()))
            .collect();
        let ctx = Ctx {
            sph: &self.sph,
            radius: &self.radius,
            smat: &self.smat,
            smass: &self.smass,
            sactive: &self.sactive,
            pair: &self.pair,
            pair_d: &pair_d,
            n_mat: self.n_mat,
            meshes: &self.meshes,
            wall_pair: &wall_pair,
            pstart: &s.pstart,
            wstart: &s.wstart,
            periodic: self.cfg.periodic_x,
            rolling: self.cfg.rolling,
            rolling_arm: self.cfg.rolling_arm,
            share: None,
            damp_mass: None,
            dt: self.cfg.dt,
            update,
        };
        let shares = match self.cfg.clump_contacts {
            ClumpContacts::Spheres => None,
            ClumpContacts::Shared => Some(ctx.shares(&self.exec, &ps, &s.bstart, &self.sbody)),
        };
        let damp = match self.cfg.contact_damping {
            ContactDamping::Body => None,
            ContactDamping::Effective => {
                Some(ctx.damping_masses(&self.exec, &ps, &ws, &s.bstart, &self.sbody, &self.bodies))
            }
        };
        let ctx = Ctx {
            share: shares.as_deref(),
            damp_mass: damp.as_ref().map(|(p, w)| (p.as_slice(), w.as_slice())),
            ..ctx
        };
        let live = self.exec.phased_blocks(
            PHASES,
            &s.blocks,
            &mut acc,
            &s.pstart,
            &mut ps,
            &s.wstart,
            &mut ws,
            &mut bt,
            |b, s0, s1, acc, ps, ws| ctx.block(s0, s1, b % PHASES == 0, acc, ps, ws),
        );
        self.wrench = acc;
        self.scratch.pslots = ps;
        self.scratch.wslots = ws;
        self.scratch.block_times = bt;
        live
    }

    /// Sphere–sphere contacts (touching slots), sorted by (i, j).
    pub fn pair_contacts(&self) -> Vec<PairContact> {
        let s = &self.scratch;
        let mut out = Vec::new();
        for i in 0..s.pstart.len().saturating_sub(1) {
            for p in &s.pslots[s.pstart[i] as usize..s.pstart[i + 1] as usize] {
                if p.touch() {
                    out.push(PairContact {
                        i: i as u32,
                        j: p.j,
                        hist: p.hist,
                    });
                }
            }
        }
        out
    }

    /// Sphere–triangle contacts (touching slots), sorted by (sphere, triangle).
    pub fn wall_contacts(&self) -> Vec<WallContact> {
        let s = &self.scratch;
        let mut out = Vec::new();
        for i in 0..s.wstart.len().saturating_sub(1) {
            for w in &s.wslots[s.wstart[i] as usize..s.wstart[i + 1] as usize] {
                if w.touch() {
                    out.push(WallContact {
                        s: i as u32,
                        tri: w.tri,
                        hist: w.hist,
                    });
                }
            }
        }
        out
    }

    /// Neighbour-list builds so far and sphere blocks of the force sums of the last build.
    pub fn neighbour_stats(&self) -> (u64, usize) {
        (
            self.scratch.builds,
            self.scratch.blocks.len().saturating_sub(1),
        )
    }

    /// Candidate pair and wall slots of the Verlet lists (the contact kernel visits every
    /// one each step).
    pub fn slot_counts(&self) -> (usize, usize) {
        (self.scratch.pslots.len(), self.scratch.wslots.len())
    }

    /// Number of sphere–sphere contacts.
    pub fn n_contacts(&self) -> usize {
        self.scratch.pslots.iter().filter(|p| p.touch()).count()
    }

    /// Installs contact histories (e.g. from a snapshot); they are matched to the neighbour
    /// lists at the next build. Contacts must name existing spheres.
    pub fn set_contact_history(
        &mut self,
        pairs: &[PairContact],
        walls: &[WallContact],
    ) -> Result<(), DemError> {
        let n = self.radius.len();
        let mut p: Vec<PairContact> = pairs.to_vec();
        p.sort_by_key(|c| (c.i, c.j));
        let mut w: Vec<WallContact> = walls.to_vec();
        w.sort_by_key(|c| (c.s, c.tri));
        if let Some(c) = p
            .iter()
            .find(|c| c.i as usize >= n || c.j as usize >= n || c.j <= c.i)
        {
            return Err(DemError::Config(format!(
                "contact ({}, {}) does not name two spheres i < j of {n}",
                c.i, c.j
            )));
        }
        if let Some(c) = w.iter().find(|c| c.s as usize >= n) {
            return Err(DemError::Config(format!(
                "wall contact of sphere {} beyond the {n} spheres",
                c.s
            )));
        }
        let s = &mut self.scratch;
        s.pstart = vec![0; n + 1];
        for c in &p {
            s.pstart[c.i as usize + 1] += 1;
        }
        s.wstart = vec![0; n + 1];
        for c in &w {
            s.wstart[c.s as usize + 1] += 1;
        }
        for i in 0..n {
            s.pstart[i + 1] += s.pstart[i];
            s.wstart[i + 1] += s.wstart[i];
        }
        s.pslots = p
            .iter()
            .map(|c| PairSlot {
                j: c.j,
                seed: f32::INFINITY,
                hist: c.hist,
            })
            .collect();
        s.wslots = w
            .iter()
            .map(|c| WallSlot {
                tri: c.tri,
                seed: f32::INFINITY,
                hist: c.hist,
            })
            .collect();
        s.need_rebuild = true;
        self.forces_ready = false;
        Ok(())
    }
}

/// Joins per-chunk (row counts, items) into a CSR start array and the items.
fn concat_csr<T>(n: usize, parts: Vec<(Vec<u32>, Vec<T>)>) -> (Vec<u32>, Vec<T>) {
    let total = parts.iter().map(|p| p.1.len()).sum();
    let mut start = Vec::with_capacity(n + 1);
    let mut items = Vec::with_capacity(total);
    start.push(0u32);
    let mut acc = 0u32;
    for (counts, it) in parts {
        for c in counts {
            acc += c;
            start.push(acc);
        }
        items.extend(it);
    }
    (start, items)
}
