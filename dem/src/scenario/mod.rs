//! Scenarios built on the engine: material set-up for a pellet class, lattice filling and
//! settling, and the concrete cases (hopper discharge, angle of repose, rotating drum,
//! Beverloo slot, the LIGGGHTS wedge benchmark), and a hopper case's LIGGGHTS inputs.

pub mod drum;
pub mod hopper;
pub mod liggghts;
pub mod repose;
pub mod slot;
pub mod wedge;

use crate::contact::{ClumpContacts, PairParams, RollingModel};
use crate::material::{MaterialDb, PelletClass, Solid, rayleigh_dt};
use crate::world::{Config, World};
use serde::Serialize;

/// Pair constants of a pellet class against itself and against steel, with both solids'
/// moduli scaled by `stiffness_scale` (the documented soft-particle choice) and JKR cohesion
/// of `surface_energy` between pellets, scaled by `stiffness_scale^(2/5)` (see
/// [`pellet_pairs_scaled`]).
pub fn pellet_pairs(
    db: &MaterialDb,
    class: &PelletClass,
    stiffness_scale: f64,
    surface_energy: f64,
) -> (PairParams, PairParams) {
    pellet_pairs_scaled(db, class, stiffness_scale, surface_energy, 0.4)
}

/// As [`pellet_pairs`], with the pellet surface energy multiplied by
/// `stiffness_scale^cohesion_exponent`.
///
/// - exponent 2/5 (Washino et al. 2018; Hærvig et al. 2017 for JKR): keeps the collisional
///   behaviour (critical sticking velocity ∝ w^(5/6) E*^(−1/3), cohesive work over the Hertz
///   overlap of an impact) of softened particles;
/// - exponent 0: keeps the JKR pull-off force `3 π γ R*` (independent of E), i.e. the
///   quasi-static Bond number pull-off / weight that governs cohesive arching.
pub fn pellet_pairs_scaled(
    db: &MaterialDb,
    class: &PelletClass,
    stiffness_scale: f64,
    surface_energy: f64,
    cohesion_exponent: f64,
) -> (PairParams, PairParams) {
    let p = class.solid.scaled(stiffness_scale);
    let s = db.steel.scaled(stiffness_scale);
    (
        PairParams::new(
            &p,
            &p,
            &db.pellet_pellet,
            surface_energy * stiffness_scale.powf(cohesion_exponent),
        ),
        PairParams::new(&p, &s, &db.pellet_steel, 0.0),
    )
}

/// Clearance between the cells of a lattice fill (hopper, heap column, pour, drum), in
/// largest pellet diameters.
pub const LATTICE_GAP: f64 = 0.15;

/// Length and diameter of the class's largest pellets (mean + 3 SD), m.
pub fn largest_pellet(class: &PelletClass) -> (f64, f64) {
    (
        class.length_mean + 3.0 * class.length_sd,
        class.diameter_mean + 3.0 * class.diameter_sd,
    )
}

/// Radius of the class's smallest spheres (diameter mean − 3 SD), m: the one that sets the
/// time step.
pub fn smallest_radius(class: &PelletClass) -> f64 {
    (class.diameter_mean - 3.0 * class.diameter_sd) / 2.0
}

/// The pellet contact model of a heap or a drum case: what a calibration varies (γ) and
/// what a diagnostic overrides (stiffness, rolling form, pellet contacts, sliding friction),
/// one struct so that both tests read one model and check it alike. Flattened into the
/// cases' JSON, so a case prints these as its own fields.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PelletModel {
    /// JKR surface energy γ between pellets, J/m² (before the stiffness scaling).
    pub surface_energy: f64,
    /// Both shear moduli × this factor (1 = the paper's).
    pub stiffness_scale: f64,
    /// The surface energy is multiplied by `stiffness_scale^cohesion_exponent`.
    pub cohesion_exponent: f64,
    /// Rolling friction form (the hopper's representative case's by default, so that γ is
    /// calibrated with the model the rate table uses).
    pub rolling: RollingModel,
    /// How the sphere contacts between two pellets add up (the hopper's option).
    pub clump_contacts: ClumpContacts,
    /// Multipliers of the pellet–pellet and pellet–steel sliding friction of materials.csv
    /// (as the hopper case's `sliding_scale`; `[1, 1]` = the paper's).
    pub sliding_scale: [f64; 2],
}

impl PelletModel {
    /// The paper's pellets at `stiffness_scale` with γ kept (exponent 0), the `cdt` rolling
    /// form, every sphere pair a contact and the paper's sliding friction.
    pub fn paper(surface_energy: f64, stiffness_scale: f64) -> Self {
        PelletModel {
            surface_energy,
            stiffness_scale,
            cohesion_exponent: 0.0,
            rolling: RollingModel::Cdt,
            clump_contacts: ClumpContacts::Spheres,
            sliding_scale: [1.0, 1.0],
        }
    }

    /// Refuses a model no run can use, naming the field (`what` names the case).
    pub fn check(&self, what: &str) -> Result<(), crate::DemError> {
        let err = |m: String| Err(crate::DemError::Config(format!("{what} case: {m}")));
        let s = self.stiffness_scale;
        if !(s.is_finite() && s > 0.0) {
            return err(format!("stiffness_scale must be positive, got {s}"));
        }
        for (name, v) in [
            ("surface_energy", self.surface_energy),
            ("sliding_scale (pellet–pellet)", self.sliding_scale[0]),
            ("sliding_scale (pellet–steel)", self.sliding_scale[1]),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return err(format!("{name} must be ≥ 0, got {v}"));
            }
        }
        if !self.cohesion_exponent.is_finite() {
            return err(format!(
                "cohesion_exponent must be finite, got {}",
                self.cohesion_exponent
            ));
        }
        Ok(())
    }

    /// Sets the engine options of this model (rolling form, pellet contacts) on `cfg`.
    pub fn configure(&self, cfg: &mut Config) {
        cfg.rolling = self.rolling;
        cfg.clump_contacts = self.clump_contacts;
    }
}

/// What a heap or a drum sets up from its pellet class: the pair constants, the time step,
/// and the largest pellet.
#[derive(Debug, Clone)]
pub struct Bed {
    pub pp: PairParams,
    pub pw: PairParams,
    pub dt: f64,
    pub l_max: f64,
    pub d_max: f64,
}

/// The [`Bed`] of a heap or a drum (`what` names it in the error): [`pellet_pairs_scaled`]
/// with each pair's sliding friction × `sliding_scale` (pellet–pellet, pellet–steel), 20 %
/// of the Rayleigh step of the smallest sphere (the paper's fraction), and the largest
/// pellet (the case checks its model with [`PelletModel::check`] first); a periodic `slice`
/// shorter than two of the pellet's lengths is refused.
pub fn bed(
    what: &str,
    db: &MaterialDb,
    class: &PelletClass,
    model: &PelletModel,
    slice: f64,
) -> Result<Bed, crate::DemError> {
    let (mut pp, mut pw) = pellet_pairs_scaled(
        db,
        class,
        model.stiffness_scale,
        model.surface_energy,
        model.cohesion_exponent,
    );
    pp.friction *= model.sliding_scale[0];
    pw.friction *= model.sliding_scale[1];
    let (l_max, d_max) = largest_pellet(class);
    if slice < 2.0 * l_max {
        return Err(crate::DemError::Config(format!(
            "{what} case: slice {slice} m shorter than two pellet lengths ({:.4} m)",
            2.0 * l_max
        )));
    }
    Ok(Bed {
        pp,
        pw,
        dt: time_step(
            &class.solid,
            smallest_radius(class),
            model.stiffness_scale,
            0.2,
        ),
        l_max,
        d_max,
    })
}

/// Time step: `fraction` of the Rayleigh step of the smallest sphere radius (the paper uses
/// 20 % of class A's).
pub fn time_step(solid: &Solid, r_min: f64, stiffness_scale: f64, fraction: f64) -> f64 {
    fraction * rayleigh_dt(r_min, &solid.scaled(stiffness_scale))
}

/// Runs until the largest body speed is below `v_tol` (checked every `every` steps) or
/// `max_time` has passed; returns the settling time used.
pub fn settle(
    w: &mut World,
    v_tol: f64,
    max_time: f64,
    every: u64,
) -> Result<f64, crate::DemError> {
    let t0 = w.time;
    loop {
        w.run(every)?;
        if w.max_speed() < v_tol || w.time - t0 >= max_time {
            return Ok(w.time - t0);
        }
    }
}
