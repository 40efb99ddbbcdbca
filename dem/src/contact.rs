//! Contact force laws: Hertz–Mindlin (no slip) with tangential history and Coulomb limit,
//! restitution damping, JKR cohesion and rolling friction.
//!
//! Conventions (all forces are on sphere *i*, `n` points from *j* to *i*):
//! - Hertz: `F_n = 4/3 E* √R* δ^1.5`, normal stiffness `S_n = 2 E* a` with `a = √(R* δ)`,
//!   tangential stiffness `S_t = 8 G* a`.
//! - Damping: `γ = 2 √(5/6) β √(S m*)` with `β = −ln e / √(ln² e + π²)` on both directions.
//! - Tangential history: the spring is rotated onto the current tangent plane (keeping its
//!   length), incremented by `v_t dt`, and rescaled when the whole tangential force, spring
//!   and damping, exceeds `μ |F_n|` (LAMMPS's rule). [`CoulombLimit::Spring`] is
//!   LIGGGHTS-PUBLIC 3.8's instead: the spring alone is held to `μ |F_n|`, the damping added
//!   only while it holds.
//! - **JKR γ convention.** pellets.csv gives the *surface energy per surface* γ as entered in
//!   the paper's DEM package, whose force law is
//!   `F = 4E*a³/(3R*) − 4√(πγE*) a^1.5`, `δ = a²/R* − 2√(πγa/E*)`. That is classical JKR
//!   with the Dupré work of adhesion `w = 2γ` (like surfaces), so the load-controlled
//!   pull-off force is `F_c = 3/2 π w R* = 3 π γ R*`. (The package's manual quotes
//!   `3/2 π γ R*`, i.e. it names `w` γ; we keep its force law and say so.) A cohesive
//!   contact forms at δ = 0 and breaks at the displacement-controlled limit
//!   `δ_c = δ(a_min)`, `a_min = (c R*/4)^(2/3)`, `c = √(2πw/E*)`. The normal force the
//!   Coulomb limit of a cohesive contact sees is a choice ([`CohesiveFriction`]): `|F_n + 2F_c|`
//!   (Thornton–Yin, the default), the repulsive Hertz part `4E*a³/(3R*)` of the JKR force, or
//!   the net normal force `|F_n|`. By default only pellet–pellet contacts are cohesive: the
//!   paper gives no pellet–steel surface energy (a hopper case can set one,
//!   `HopperCase::wall_surface_energy`; a wall is then a cohesive partner of R* = r).
//! - Rolling friction: [`RollingModel::Directional`] is the constant directional torque
//!   `τ_i = −μ_r |F_n| r_i ω̂_i` on each sphere (the paper's DEM package), with the arm `r_i`
//!   the sphere's radius or, as that package's manual defines it, the distance from the
//!   contact point to the body's centre of mass ([`RollingArm`]); [`RollingModel::Cdt`]
//!   is LIGGGHTS's `cdt`: `τ_i = −μ_r F_n,el R* ω̂_rel`, `ω_rel = ω_i − ω_j` with its normal
//!   (twisting) part removed, and `τ_j = −τ_i`. At a wall both forms take the sphere's
//!   rotation relative to the wall's, `ω_i − ω_wall` (the drum's spin; zero for a fixed or
//!   lifted wall), so a pellet carried rigidly by a spinning wall feels none. At a cohesive
//!   contact the normal force of either torque is a choice ([`RollingLoad`]): the net force
//!   (the default, above) or the repulsive Hertz part `4E*a³/(3R*)` of the JKR force.
//!   Neither form caps the torque (LIGGGHTS's `cdt` has no cap either): it keeps its full
//!   size however small the spin it resists, so near rest it overshoots and reverses each
//!   step, and the spin is left at a residual that no longer decays (below half a step's
//!   change `μ_r F_n r dt / I`; a class-A sphere that rolled to rest on steel at 20 % of
//!   the Rayleigh step kept 1.6e-4 rad/s, creeping at 2.6e-7 m/s, with its half-step ω
//!   swinging by ±8e-3 rad/s about it).

use crate::V3;
use crate::material::{PairCoeffs, Solid};

/// Rolling friction form (`--rolling directional|cdt|none`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
pub enum RollingModel {
    None,
    /// Constant directional torque on each sphere from its own angular velocity.
    Directional,
    /// LIGGGHTS `rolling_friction cdt`.
    Cdt,
}

/// Lever arm `r_i` of the directional rolling torque `−μ_r |F_n| r_i ω̂_i`
/// (`--rolling-arm sphere|body`; the `cdt` form always uses `R*`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum RollingArm {
    /// The radius of the sphere in contact (the per-sphere reading of the torque).
    #[default]
    Sphere,
    /// The distance from the contact point to the centre of mass of the sphere's body:
    /// the paper's package's manual ("the distance of the contact point from the center of
    /// mass"). For a rod it reaches half the rod's length at an end sphere, so a rod lying
    /// on a wall resists rolling and spinning more than its spheres would.
    Body,
}

/// How the sphere-pair contacts between two bodies (clumps) add up.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum ClumpContacts {
    /// Every touching sphere pair is a full contact of its own (the seed's bonded-sphere
    /// pellets, and the multi-sphere method as usually implemented): two rods lying side
    /// by side press, cohere and resist sliding through up to a dozen contacts.
    #[default]
    Spheres,
    /// The touching sphere pairs of two bodies share one contact's worth of force: each
    /// carries the fraction `e_k / Σ e` of its own force (elastic, damping, cohesive,
    /// tangential and rolling alike), with `e` the overlap beyond the pair's breaking
    /// overlap, so the shares change continuously as contacts form and break. With equal
    /// overlaps the bodies press and cohere like one sphere pair. A per-clump-pair
    /// normalisation of the over-stiffness and multiplied cohesion of multi-sphere
    /// contacts (Berry, Zhang and Haeri, Powder Technol. 416 (2023) 118209, discuss the
    /// errors; the overlap weighting is this engine's): a diagnostic, not a calibrated
    /// model. The Coulomb limit scales with the normal force, so the friction ratio of a
    /// clump pair is unchanged.
    Shared,
}

/// Which normal force bounds the tangential force of a cohesive (JKR) contact,
/// `|F_t| ≤ μ N`. Without cohesion all three are the plain `|F_n|`.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum CohesiveFriction {
    /// `N = |F_n + 2F_c|` (Thornton & Yin 1991): the load measured from the pull-off force,
    /// so a contact at zero load resists sliding with `2 μ F_c`.
    #[default]
    ThorntonYin,
    /// `N = 4E*a³/(3R*)`: the repulsive (Hertz) part of the JKR force only; at zero load
    /// (a₀³ = 9πwR*²/(2E*)) that is `4 F_c`, at pull-off `F_c`, so it is never below the
    /// Thornton–Yin load.
    Repulsive,
    /// `N = |F_n|`: the net normal force, cohesion gives no extra sliding resistance.
    Net,
}

/// What the Coulomb limit `μ N` holds (`--coulomb-limit total|spring`). The two rules agree
/// while a contact sticks with little damping force and differ when the tangential damping
/// is large, at the first steps of an impact and in fast sliding.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum CoulombLimit {
    /// The whole tangential force, spring and damping, is held to `μ N`, and the spring is
    /// cut back to match (LAMMPS's `gran/hertz/history`; the engine's default).
    #[default]
    Total,
    /// The spring force alone is held to `μ N`; the damping force is added only while the
    /// spring holds, so the total may exceed `μ N` (LIGGGHTS-PUBLIC 3.8's `tangential
    /// history`, a diagnostic for the comparison with it). While sliding the force is the
    /// capped spring alone, along its own direction, so it too always opposes a slide in
    /// one direction (it does not have [`CoulombLimit::Total`]'s reversed spring).
    Spring,
    /// The whole tangential force is held to `μ N` as by [`CoulombLimit::Total`], but the
    /// stored spring is set to the capped force alone, `s = −F_t/k_t` (length `μN/k_t`
    /// along the capped force), with no damping folded into it. `Total` stores
    /// `(s + v_t γ_t/k_t)·(μN/|F_t|) − v_t γ_t/k_t`: when the damping force alone exceeds
    /// `μN` that spring points against the force, up to `γ_t|v_t|/k_t` long (1350 times
    /// the elastic limit in a pellet's slide on steel), and a few per cent drop of the
    /// sliding speed in one step then turns the capped force along the slip (power in).
    /// Under this rule the force of a slide in one direction always opposes it, and
    /// `|F_t| ≤ μN` always. Opt-in (`--coulomb-limit spring-capped`); the shipped table
    /// keeps `Total`.
    SpringCapped,
}

/// Whether the normal force of a contact without cohesion may pull
/// (`--damping-tension pull|clamp`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum DampingTension {
    /// `F_n = F_Hertz − γ_n v_n` as it comes: near the end of a contact the damping term
    /// outweighs the small elastic force and the contact pulls (in the last ~20–26 % of a
    /// pellet impact), and the Coulomb limit `μ|F_n|` then grows with the pull (the
    /// engine's default, as LIGGGHTS's Hertz model without `limitForce`).
    #[default]
    Pull,
    /// A contact without cohesion never pulls: `F_n = max(0, F_Hertz − γ_n v_n)`, so the
    /// Coulomb limit is 0 where the damping would have pulled (LIGGGHTS's `limitForce on`).
    /// Cohesive (JKR) contacts are not affected. Opt-in; the shipped table keeps `Pull`.
    Clamp,
}

/// Which mass sets a contact's damping, `γ = 2√(5/6) β √(S m*)` (`--contact-damping
/// body|effective`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum ContactDamping {
    /// `m*` from the two bodies' masses alone, `M_i M_j/(M_i + M_j)` (a wall: `M_i`), for
    /// every sphere contact (the engine's default and revision 2's model). With N sphere
    /// contacts of one body pair in parallel the stiffness adds and the damping ratio is
    /// about √N too high, and an off-centre impact, whose true effective mass is smaller
    /// (about M/3 at a rod's end), is over-damped as well: a class-A rod landing flat on
    /// steel rebounds with e ≈ 0.09 for the input 0.46.
    #[default]
    Body,
    /// The contacts between one body and one partner (another body, or one wall mesh)
    /// share the damping of one contact of the pair's summed stiffness and its effective
    /// mass along the normal: `1/m* = Σ_b (1/M_b + (r̄_b × n̄)ᵀ I_b⁻¹ (r̄_b × n̄))` at the
    /// stiffness-weighted mean contact point `r̄_b` (from body b's centre) and mean normal
    /// `n̄`; contact k carries `m*_k = m* w_k/Σw`, `w = √(R*(δ − δ_c))` ∝ its normal
    /// stiffness, so that `Σ_k γ_k = 2√(5/6) β √(S_tot m*)`. A single contact gets the
    /// standard effective mass along its normal. Opt-in; the shipped table keeps `Body`.
    Effective,
}

/// Which normal force sets the rolling-friction torque of a cohesive (JKR) contact
/// (`--rolling-load net|repulsive`). Without cohesion both are the Hertz force (the total
/// normal force, damping included, for the directional form, as before).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum RollingLoad {
    /// The net normal force: `|F_n|` (directional form) or the net JKR elastic force
    /// `|4E*a³/(3R*) − √(8πwE*a³)|` (`cdt`). A cohesive contact at zero load carries no
    /// rolling resistance.
    #[default]
    Net,
    /// The repulsive (Hertz) part `4E*a³/(3R*)` of the JKR force, for both forms, as
    /// LIGGGHTS's `cdt` takes `k_n δ_n` and leaves an added cohesion force out: at zero
    /// load that is `4 F_c`.
    Repulsive,
}

/// Pre-computed constants of one material pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairParams {
    pub e_star: f64,
    pub g_star: f64,
    /// Positive damping ratio from the restitution coefficient.
    pub beta: f64,
    pub friction: f64,
    pub rolling_friction: f64,
    /// Dupré work of adhesion w (J/m²); 0 for no cohesion.
    pub work_adhesion: f64,
    /// Normal force of the Coulomb limit of a cohesive contact.
    pub cohesive_friction: CohesiveFriction,
    /// Normal force of the rolling torque of a cohesive contact.
    pub rolling_load: RollingLoad,
    /// What the Coulomb limit holds.
    pub coulomb_limit: CoulombLimit,
    /// Whether a contact without cohesion may pull.
    pub damping_tension: DampingTension,
}

/// Damping ratio β (positive) of restitution e.
pub fn beta_of_restitution(e: f64) -> f64 {
    if e >= 1.0 {
        return 0.0;
    }
    let l = e.max(1e-6).ln();
    -l / (l * l + std::f64::consts::PI.powi(2)).sqrt()
}

impl PairParams {
    /// Pair constants from two solids, the pair coefficients and the surface energy γ of
    /// both surfaces (0 for no cohesion).
    pub fn new(a: &Solid, b: &Solid, c: &PairCoeffs, surface_energy: f64) -> Self {
        let (ea, eb) = (a.young(), b.young());
        let e_star = 1.0 / ((1.0 - a.poisson.powi(2)) / ea + (1.0 - b.poisson.powi(2)) / eb);
        let g_star = 1.0
            / (2.0 * (2.0 - a.poisson) * (1.0 + a.poisson) / ea
                + 2.0 * (2.0 - b.poisson) * (1.0 + b.poisson) / eb);
        PairParams {
            e_star,
            g_star,
            beta: beta_of_restitution(c.restitution),
            friction: c.friction,
            rolling_friction: c.rolling_friction,
            work_adhesion: 2.0 * surface_energy,
            cohesive_friction: CohesiveFriction::default(),
            rolling_load: RollingLoad::default(),
            coulomb_limit: CoulombLimit::default(),
            damping_tension: DampingTension::default(),
        }
    }

    /// The normal force of the rolling torque of contact output `o` under `model`
    /// ([`RollingLoad`]); 0 for [`RollingModel::None`].
    #[inline(always)]
    pub fn rolling_normal(&self, o: &ContactOutput, model: RollingModel) -> f64 {
        if self.work_adhesion > 0.0 && self.rolling_load == RollingLoad::Repulsive {
            return o.fn_repulsive;
        }
        match model {
            RollingModel::None => 0.0,
            RollingModel::Directional => o.fn_total,
            RollingModel::Cdt => o.fn_elastic.abs(),
        }
    }

    /// `c = √(2πw/E*)` of the JKR relations.
    fn jkr_c(&self) -> f64 {
        (2.0 * std::f64::consts::PI * self.work_adhesion / self.e_star).sqrt()
    }

    /// Overlap (negative) at which a cohesive contact breaks; 0 without cohesion.
    pub fn break_overlap(&self, r_eff: f64) -> f64 {
        if self.work_adhesion <= 0.0 {
            return 0.0;
        }
        let c = self.jkr_c();
        let a_min = (c * r_eff / 4.0).powf(2.0 / 3.0);
        a_min * a_min / r_eff - c * a_min.sqrt()
    }

    /// Load-controlled JKR pull-off force `3/2 π w R*`.
    pub fn pull_off_force(&self, r_eff: f64) -> f64 {
        1.5 * std::f64::consts::PI * self.work_adhesion * r_eff
    }

    /// JKR force and contact radius (kept out of line: the Hertz path is the hot one),
    /// the radius solve started from `seed` (see [`PairParams::normal_elastic_seeded`]).
    #[inline(never)]
    fn jkr_elastic(&self, r_eff: f64, delta: f64, seed: &mut f32) -> (f64, f64) {
        let s = self.jkr_root(r_eff, delta, *seed);
        *seed = s as f32;
        let a = s * s;
        let f = 4.0 * self.e_star * a * a * a / (3.0 * r_eff)
            - 2.0 * (2.0 * std::f64::consts::PI * self.work_adhesion * self.e_star).sqrt() * a * s;
        (f, a)
    }

    /// JKR contact radius on the stable branch for overlap δ (≥ break overlap).
    pub fn jkr_radius(&self, r_eff: f64, delta: f64) -> f64 {
        let s = self.jkr_root(r_eff, delta, f32::INFINITY);
        s * s
    }

    /// `s = √a` of the stable JKR branch: the larger root of `g(s) = s⁴/R − c s − δ`, by
    /// Newton to a step of 1e-12 s. `g` is convex for s > 0, so from any start right of
    /// the stable root the iterates fall onto it monotonically, and from a start between
    /// g's minimum and the root the first step lands right of it. The cold start
    /// `(Rδ)^¼ + (cR)^⅓` lies right of the root; a `warm` start (the contact's root of the
    /// step before, which moves by a small fraction between steps) is taken where g rises
    /// there and its first step does not more than double it, and otherwise the cold one.
    fn jkr_root(&self, r_eff: f64, delta: f64, warm: f32) -> f64 {
        let c = self.jkr_c();
        let inv_r = 1.0 / r_eff;
        let newton = |s: f64| {
            let s3 = s * s * s;
            let dg = 4.0 * s3 * inv_r - c;
            (dg > 0.0).then(|| (s3 * s * inv_r - c * s - delta) / dg)
        };
        let w = warm as f64;
        let (mut s, mut step) = match (w.is_finite() && w > 0.0).then(|| newton(w)).flatten() {
            Some(st) if st > -w => (w, st),
            _ => {
                let s0 = (r_eff * delta.max(0.0)).sqrt().sqrt() + (c * r_eff).cbrt();
                match newton(s0) {
                    Some(st) => (s0, st),
                    None => return s0,
                }
            }
        };
        for _ in 0..40 {
            s -= step;
            if step.abs() <= 1e-12 * s {
                break;
            }
            match newton(s) {
                Some(st) => step = st,
                None => break,
            }
        }
        s
    }

    /// Elastic normal force (repulsive positive) and contact radius at overlap δ.
    #[inline(always)]
    pub fn normal_elastic(&self, r_eff: f64, delta: f64) -> (f64, f64) {
        let mut cold = f32::INFINITY;
        self.normal_elastic_seeded(r_eff, delta, &mut cold)
    }

    /// [`PairParams::normal_elastic`] with the JKR radius solve started from `seed`, the
    /// contact's `√a` of the step before (`∞` or 0: no warm start), which it updates for a
    /// cohesive pair and leaves as it is otherwise. The start changes the result only
    /// within the solve's tolerance (1e-12 of `√a`).
    #[inline(always)]
    pub fn normal_elastic_seeded(&self, r_eff: f64, delta: f64, seed: &mut f32) -> (f64, f64) {
        if self.work_adhesion > 0.0 {
            self.jkr_elastic(r_eff, delta, seed)
        } else if delta > 0.0 {
            let a = (r_eff * delta).sqrt();
            (4.0 / 3.0 * self.e_star * a * delta, a)
        } else {
            (0.0, 0.0)
        }
    }
}

/// State carried by a contact from step to step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct History {
    /// Tangential spring displacement.
    pub shear: V3,
}

/// Geometry and kinematics of one contact, ready for the force law.
#[derive(Debug, Clone, Copy)]
pub struct ContactInput {
    /// Unit normal from j (or the wall) to i.
    pub n: V3,
    /// Overlap (negative inside the JKR neck).
    pub delta: f64,
    pub r_eff: f64,
    pub m_eff: f64,
    /// Relative velocity of i's contact point with respect to j's.
    pub v_rel: V3,
}

/// Result of the force law on sphere i.
#[derive(Debug, Clone, Copy)]
pub struct ContactOutput {
    pub force: V3,
    /// Elastic normal force (for the `cdt` rolling torque).
    pub fn_elastic: f64,
    /// Magnitude of the total normal force.
    pub fn_total: f64,
    /// Repulsive (Hertz) part of the elastic normal force, `4E*a³/(3R*)` at the contact
    /// radius `a` (equal to `fn_elastic` without cohesion).
    pub fn_repulsive: f64,
}

/// Per-pair constants of the force law that do not depend on the contact (computed once per
/// force evaluation, not once per contact).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Derived {
    /// `2 √(5/6) β`: damping coefficient per `√(S m*)`.
    damp: f64,
    /// `√(S_t / S_n) = 2 √(G*/E*)`: tangential over normal damping.
    gt_per_gn: f64,
    /// `k³` of the breaking overlap `δ_c = k R*^⅓` (0 without cohesion).
    break_k3: f64,
}

impl PairParams {
    /// The contact-independent constants of [`contact_force_with`].
    pub fn derived(&self) -> Derived {
        // δ_c = a²/R − c √a at a = (cR/4)^⅔ is k R^⅓ with k = q^⁴ᐟ³ − 4q q^⅓ = −3 q^⁴ᐟ³,
        // q = c/4.
        let k = if self.work_adhesion > 0.0 {
            let q = self.jkr_c() / 4.0;
            -3.0 * q * q.cbrt()
        } else {
            0.0
        };
        Derived {
            damp: 2.0 * (5.0f64 / 6.0).sqrt() * self.beta,
            gt_per_gn: 2.0 * (self.g_star / self.e_star).sqrt(),
            break_k3: k * k * k,
        }
    }
}

impl Derived {
    /// True when a cohesive contact of R* at overlap δ ≤ 0 has passed its breaking overlap
    /// ([`PairParams::break_overlap`]): `δ < k R^⅓`, compared as `δ³ < k³ R` (the cube
    /// is monotonic), which takes no root per contact.
    #[inline(always)]
    pub fn breaks(&self, r_eff: f64, delta: f64) -> bool {
        delta * delta * delta < self.break_k3 * r_eff
    }
}

/// Hertz–Mindlin (+JKR) force on i; updates the tangential history.
#[inline]
pub fn contact_force(p: &PairParams, c: &ContactInput, h: &mut History, dt: f64) -> ContactOutput {
    let mut cold = f32::INFINITY;
    contact_force_with(p, &p.derived(), c, h, &mut cold, dt)
}

/// [`contact_force`] with the pair's [`Derived`] constants given, and the JKR radius
/// solve's warm start `seed` ([`PairParams::normal_elastic_seeded`]; `∞`: none).
#[inline(always)]
pub fn contact_force_with(
    p: &PairParams,
    d: &Derived,
    c: &ContactInput,
    h: &mut History,
    seed: &mut f32,
    dt: f64,
) -> ContactOutput {
    let r = roots(p, c, h, seed);
    contact_force_rooted(p, d, c, &r, h, dt)
}

/// The square roots of the force law that depend only on the overlap, the masses and the
/// old spring, split from [`contact_force_rooted`] so that a kernel may evaluate them for
/// several contacts in a row. (The engine's kernel does not: a batched variant was measured
/// 11 % slower on the wedge benchmark; `contact_force_with` chains the two.)
#[derive(Debug, Clone, Copy, Default)]
pub struct Roots {
    /// Elastic normal force.
    fe: f64,
    /// Contact radius.
    a: f64,
    /// `√(S_n m*)`.
    snm: f64,
    /// Length-keeping factor of the rotated spring, `|s| / |s − n (s·n)|` (1 if undefined).
    rot: f64,
}

/// [`Roots`] of one contact (`seed` as for [`contact_force_with`]).
#[inline(always)]
pub fn roots(p: &PairParams, c: &ContactInput, h: &History, seed: &mut f32) -> Roots {
    let (fe, a) = p.normal_elastic_seeded(c.r_eff, c.delta, seed);
    let sn = 2.0 * p.e_star * a;
    let old = h.shear;
    let old_mag2 = old.norm_squared();
    let mut rot = 1.0;
    if old_mag2 > 0.0 {
        let m2 = (old - c.n * old.dot(&c.n)).norm_squared();
        if m2 > 0.0 {
            rot = (old_mag2 / m2).sqrt();
        }
    }
    Roots {
        fe,
        a,
        snm: (sn * c.m_eff).sqrt(),
        rot,
    }
}

/// The force law given its [`Roots`].
#[inline(always)]
pub fn contact_force_rooted(
    p: &PairParams,
    d: &Derived,
    c: &ContactInput,
    r: &Roots,
    h: &mut History,
    dt: f64,
) -> ContactOutput {
    let (fe, a) = (r.fe, r.a);
    let st = 8.0 * p.g_star * a;
    // γ = 2 √(5/6) β √(S m*) for both directions; √(S_t m*) = √(S_t/S_n) √(S_n m*).
    let gn = d.damp * r.snm;
    let gt = gn * d.gt_per_gn;
    let vn = c.v_rel.dot(&c.n);
    let mut fn_total = fe - gn * vn;
    if fn_total < 0.0 && p.damping_tension == DampingTension::Clamp && p.work_adhesion <= 0.0 {
        fn_total = 0.0;
    }
    let vt = c.v_rel - c.n * vn;
    // Rotate the old spring onto the tangent plane, keeping its length.
    let old = h.shear;
    let mut shear = (old - c.n * old.dot(&c.n)) * r.rot;
    shear += vt * dt;
    let mut ft = -(shear * st) - vt * gt;
    // The Hertz part of the JKR force at contact radius a (the Hertz force itself without
    // cohesion): a Coulomb limit and a rolling load may use it.
    let fn_repulsive = if p.work_adhesion > 0.0 {
        4.0 * p.e_star * a * a * a / (3.0 * c.r_eff)
    } else {
        fe
    };
    let limit_n = if p.work_adhesion > 0.0 {
        match p.cohesive_friction {
            CohesiveFriction::ThorntonYin => (fn_total + 2.0 * p.pull_off_force(c.r_eff)).abs(),
            CohesiveFriction::Repulsive => fn_repulsive,
            CohesiveFriction::Net => fn_total.abs(),
        }
    } else {
        fn_total.abs()
    };
    let f_coul = p.friction * limit_n;
    match p.coulomb_limit {
        CoulombLimit::Total => {
            // Both sides are non-negative: compare squares and take the root only when
            // sliding.
            let ftm2 = ft.norm_squared();
            if ftm2 > f_coul * f_coul {
                let ftm = ftm2.sqrt();
                if ftm > 0.0 && st > 0.0 {
                    let s = f_coul / ftm;
                    shear = (shear + vt * (gt / st)) * s - vt * (gt / st);
                    ft *= s;
                } else {
                    shear = V3::zeros();
                    ft = V3::zeros();
                }
            }
        }
        CoulombLimit::SpringCapped => {
            let ftm2 = ft.norm_squared();
            if ftm2 > f_coul * f_coul {
                let ftm = ftm2.sqrt();
                if ftm > 0.0 && st > 0.0 {
                    ft *= f_coul / ftm;
                    shear = ft * (-1.0 / st);
                } else {
                    shear = V3::zeros();
                    ft = V3::zeros();
                }
            }
        }
        CoulombLimit::Spring => {
            // The spring alone against the limit; sliding drops the damping force.
            let fs = -(shear * st);
            let fs2 = fs.norm_squared();
            if fs2 > f_coul * f_coul {
                let s = f_coul / fs2.sqrt();
                shear *= s;
                ft = fs * s;
            }
        }
    }
    h.shear = shear;
    ContactOutput {
        force: c.n * fn_total + ft,
        fn_elastic: fe,
        fn_total: fn_total.abs(),
        fn_repulsive,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::MaterialDb;

    fn pp(gamma: f64) -> PairParams {
        let db = MaterialDb::paper();
        let a = db.class("A").unwrap().solid;
        PairParams::new(&a, &a, &db.pellet_pellet, gamma)
    }

    #[test]
    fn warm_started_jkr_radius_equals_the_cold_solve() {
        // A contact loaded, unloaded to just short of its breaking overlap and reloaded,
        // its solve started each step from the step before's root as a pair slot does:
        // the roots agree with the cold solve to the solve's tolerance, near the break
        // (where g' → 0) too, and a start from a far root or none falls back to cold.
        let p = pp(0.22);
        let r = 1.6e-3;
        let dc = p.break_overlap(r);
        let top = 4e-5;
        let n = 2000;
        let path = (0..=n)
            .map(|k| top * k as f64 / n as f64)
            .chain((0..=n).map(|k| top - (top - dc * (1.0 - 1e-6)) * k as f64 / n as f64))
            .chain((0..=n).map(|k| dc + (top - dc) * k as f64 / n as f64));
        let mut seed = f32::INFINITY;
        let mut steps = 0;
        for delta in path {
            let (fw, aw) = p.normal_elastic_seeded(r, delta, &mut seed);
            let (fc, ac) = p.normal_elastic(r, delta);
            // At the break itself the two roots meet: g is flat there, so any solve
            // determines `a`, and the force with it, only to about √ε.
            let tol = if (delta / dc - 1.0).abs() < 1e-5 {
                1e-7
            } else {
                1e-10
            };
            assert!(
                (aw / ac - 1.0).abs() < tol,
                "δ {delta:e}: a {aw:e} against {ac:e}"
            );
            assert!(
                (fw - fc).abs() < tol * p.pull_off_force(r),
                "δ {delta:e}: F {fw:e} against {fc:e}"
            );
            assert_eq!(seed, aw.sqrt() as f32);
            steps += 1;
        }
        assert_eq!(steps, 3 * (n + 1));
        for bad in [0.0, f32::INFINITY, 1e-9, 10.0] {
            let mut s = bad;
            let a = p.normal_elastic_seeded(r, 1e-5, &mut s).1;
            assert!(
                (a / p.jkr_radius(r, 1e-5) - 1.0).abs() < 1e-10,
                "seed {bad}"
            );
        }
        // A pair without cohesion leaves the seed as it is.
        let mut s = 7.0f32;
        pp(0.0).normal_elastic_seeded(r, 1e-5, &mut s);
        assert_eq!(s, 7.0);
    }

    #[test]
    fn breaking_test_matches_the_breaking_overlap() {
        let p = pp(0.22);
        let d = p.derived();
        for r in [0.5e-3, 1.6e-3, 3e-3] {
            let dc = p.break_overlap(r);
            assert!(dc < 0.0);
            assert!(!d.breaks(r, dc * (1.0 - 1e-9)), "R {r}: holds just inside");
            assert!(d.breaks(r, dc * (1.0 + 1e-9)), "R {r}: breaks just beyond");
        }
        assert_eq!(pp(0.0).derived().break_k3, 0.0);
    }

    #[test]
    fn hertz_force_follows_three_halves_power() {
        // Against the analytic Hertz law F = 4/3 E* √R δ^1.5 computed independently here.
        let p = pp(0.0);
        let e = 2.0 * 16.64e6 * 1.4;
        let e_star = e / (2.0 * (1.0 - 0.16));
        let r = 0.8e-3;
        for delta in [1e-7, 1e-6, 1e-5, 1e-4] {
            let (f, _) = p.normal_elastic(r, delta);
            let exact = 4.0 / 3.0 * e_star * r.sqrt() * delta.powf(1.5);
            assert!((f / exact - 1.0).abs() < 1e-12, "δ={delta}: {f} vs {exact}");
        }
        // Doubling δ multiplies F by 2^1.5 (the law, not just a constant).
        let r1 = p.normal_elastic(r, 2e-5).0 / p.normal_elastic(r, 1e-5).0;
        assert!((r1 - 2f64.powf(1.5)).abs() < 1e-12);
        assert_eq!(p.normal_elastic(r, -1e-6).0, 0.0);
    }

    #[test]
    fn jkr_pull_off_matches_analytic() {
        // The most tensile force along the stable branch is the load-controlled pull-off
        // force 3/2 π w R* (w = 2γ). Scan δ finely from the break point to zero.
        let p = pp(0.15);
        let r = 0.8e-3;
        let dc = p.break_overlap(r);
        assert!(dc < 0.0);
        let mut fmin = f64::INFINITY;
        for i in 0..=20000 {
            let d = dc + (0.0 - dc) * i as f64 / 20000.0;
            fmin = fmin.min(p.normal_elastic(r, d).0);
        }
        let analytic = -p.pull_off_force(r);
        assert!((fmin / analytic - 1.0).abs() < 1e-4, "{fmin} vs {analytic}");
        assert!((analytic + 3.0 * std::f64::consts::PI * 0.15 * r).abs() < 1e-15);
        // At zero force the radius is the JKR zero-load radius a0 = (9πwR²/(2E*))^(1/3)
        // (classical JKR with E* and w).
        let a0 = (9.0 * std::f64::consts::PI * p.work_adhesion * r * r / (2.0 * p.e_star))
            .powf(1.0 / 3.0);
        let d0 =
            a0 * a0 / r - (2.0 * std::f64::consts::PI * p.work_adhesion * a0 / p.e_star).sqrt();
        let (f0, a) = p.normal_elastic(r, d0);
        assert!(
            f0.abs() < 1e-9 * p.pull_off_force(r) && (a / a0 - 1.0).abs() < 1e-9,
            "{f0} {a}"
        );
    }

    #[test]
    fn cohesive_sliding_limit_follows_the_chosen_normal_force() {
        // A contact held at the JKR zero-load overlap (F_n = 0) and sheared far beyond its
        // elastic range slides at μN: N = 2F_c (Thornton–Yin), 4F_c (the repulsive part at
        // a0, since 4E*a0³/(3R*) = 6πwR* = 4F_c), 0 (net force).
        let r = 0.8e-3;
        let mut p = pp(0.15);
        let fc = p.pull_off_force(r);
        let a0 = (9.0 * std::f64::consts::PI * p.work_adhesion * r * r / (2.0 * p.e_star))
            .powf(1.0 / 3.0);
        let d0 =
            a0 * a0 / r - (2.0 * std::f64::consts::PI * p.work_adhesion * a0 / p.e_star).sqrt();
        for (mode, n_expected) in [
            (CohesiveFriction::ThorntonYin, 2.0 * fc),
            (CohesiveFriction::Repulsive, 4.0 * fc),
            (CohesiveFriction::Net, 0.0),
        ] {
            p.cohesive_friction = mode;
            let input = ContactInput {
                n: V3::z(),
                delta: d0,
                r_eff: r,
                m_eff: 1e-4,
                v_rel: V3::zeros(),
            };
            let mut h = History {
                shear: V3::new(1e-3, 0.0, 0.0),
            };
            let o = contact_force(&p, &input, &mut h, 1e-6);
            let ft = (o.force - V3::z() * o.force.z).norm();
            let limit = p.friction * n_expected;
            assert!(
                (ft - limit).abs() <= 1e-9 * fc,
                "{mode:?}: |F_t| = {ft:e}, μN = {limit:e}"
            );
            assert!(o.force.z.abs() < 1e-9 * fc, "zero load: {}", o.force.z);
        }
        // Without cohesion the modes coincide (plain Coulomb on |F_n|).
        let mut q = pp(0.0);
        let input = ContactInput {
            n: V3::z(),
            delta: 1e-5,
            r_eff: r,
            m_eff: 1e-4,
            v_rel: V3::zeros(),
        };
        let mut out = Vec::new();
        for mode in [CohesiveFriction::ThorntonYin, CohesiveFriction::Net] {
            q.cohesive_friction = mode;
            let mut h = History {
                shear: V3::new(1e-3, 0.0, 0.0),
            };
            out.push(contact_force(&q, &input, &mut h, 1e-6).force);
        }
        assert_eq!(out[0], out[1]);
    }

    #[test]
    fn damping_ratio_of_elastic_is_zero() {
        assert_eq!(beta_of_restitution(1.0), 0.0);
        assert!(beta_of_restitution(0.36) > beta_of_restitution(0.46));
    }

    #[test]
    fn the_coulomb_limit_holds_the_whole_force_or_the_spring_alone() {
        // A fresh contact (no spring yet) of pellet A without cohesion, 1 µm of overlap,
        // sliding at `v` m/s tangentially for one step of 1e-6 s: the spring has grown by
        // v·dt, the damping force is γ_t v. Slow, both are under μ F_n and the rules agree;
        // fast, the damping alone exceeds μ F_n while the spring does not (the total rule
        // cuts the whole force to μ F_n, the spring rule keeps spring + damping), and
        // faster still the spring exceeds it too (both give μ F_n, the spring rule without
        // damping: the spring itself is the force).
        let base = pp(0.0);
        let r = 1.6e-3;
        let dt = 1e-6;
        let run = |rule: CoulombLimit, v: f64| {
            let p = PairParams {
                coulomb_limit: rule,
                ..base
            };
            let input = ContactInput {
                n: V3::z(),
                delta: 1e-6,
                r_eff: r,
                m_eff: 1e-4,
                v_rel: V3::new(v, 0.0, 0.0),
            };
            let mut h = History::default();
            let o = contact_force(&p, &input, &mut h, dt);
            (o.force.x, o.force.z, h.shear.x)
        };
        let (_, fn0, _) = run(CoulombLimit::Total, 0.0);
        let limit = base.friction * fn0;
        let d = base.derived();
        let a = (r * 1e-6f64).sqrt();
        let st = 8.0 * base.g_star * a;
        let gt = d.damp * (2.0 * base.e_star * a * 1e-4).sqrt() * d.gt_per_gn;
        // Speeds: well under the limit; damping alone over it; the spring over it too.
        let (slow, mid, fast) = (
            0.1 * limit / (gt + st * dt),
            2.0 * limit / gt,
            2.0 * limit / (st * dt),
        );
        assert!(gt * mid > limit && st * dt * mid < limit && st * dt * fast > limit);
        let (ft, _, s) = run(CoulombLimit::Total, slow);
        assert_eq!((ft, s), {
            let (f, _, s) = run(CoulombLimit::Spring, slow);
            (f, s)
        });
        assert!((ft + (st * dt + gt) * slow).abs() < 1e-9 * ft.abs());
        let (ft, _, _) = run(CoulombLimit::Total, mid);
        assert!((ft.abs() - limit).abs() < 1e-9 * limit, "{ft} vs {limit}");
        let (ft, _, s) = run(CoulombLimit::Spring, mid);
        assert!((ft + (st * dt + gt) * mid).abs() < 1e-9 * ft.abs(), "{ft}");
        assert!(ft.abs() > 1.5 * limit && (s - mid * dt).abs() < 1e-12 * s);
        let (ft, _, s) = run(CoulombLimit::Spring, fast);
        assert!((ft.abs() - limit).abs() < 1e-9 * limit && (ft + st * s).abs() < 1e-9 * limit);
    }
}
