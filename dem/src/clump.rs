//! Rigid multi-sphere clumps: sphere layouts, mass and principal inertia from the layout, and
//! the seed's pellet (six equal spheres in a line) with sizes drawn from pellets.csv.

use crate::V3;
use crate::material::PelletClass;

/// A rigid body made of spheres, in its principal frame (centre of mass at the origin).
#[derive(Debug, Clone, PartialEq)]
pub struct Clump {
    pub offsets: Vec<V3>,
    pub radii: Vec<f64>,
    pub mass: f64,
    /// Principal moments of inertia about the body axes.
    pub inertia: V3,
}

impl Clump {
    /// One sphere.
    pub fn sphere(r: f64, density: f64) -> Self {
        let m = density * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        let i = 0.4 * m * r * r;
        Clump {
            offsets: vec![V3::zeros()],
            radii: vec![r],
            mass: m,
            inertia: V3::new(i, i, i),
        }
    }

    /// Spheres of radius `r` centred at `xs` on the body x axis. Mass and inertia are those
    /// of the union of the spheres (overlaps counted once), integrated exactly slice by slice
    /// (the union is axisymmetric), then scaled to `mass` if given.
    pub fn collinear(xs: &[f64], r: f64, density: f64, mass: Option<f64>) -> Self {
        let x0 = xs.iter().cloned().fold(f64::INFINITY, f64::min) - r;
        let x1 = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + r;
        // Midpoint rule on 4000 slices: the profile is piecewise smooth, error < 1e-5.
        let n = 4000;
        let h = (x1 - x0) / n as f64;
        let profile = |k: usize| {
            let x = x0 + (k as f64 + 0.5) * h;
            let rho2 = xs
                .iter()
                .map(|c| r * r - (x - c) * (x - c))
                .fold(0.0f64, f64::max);
            (x, rho2, std::f64::consts::PI * rho2 * h)
        };
        let (mut v, mut mx, mut i_ax) = (0.0, 0.0, 0.0);
        for k in 0..n {
            let (x, rho2, dv) = profile(k);
            v += dv;
            mx += dv * x;
            // A disc of radius ρ: axial moment ρ²/2 per unit mass.
            i_ax += 0.5 * rho2 * dv;
        }
        let xc = mx / v;
        // Transverse moment about the centre: ∫ (ρ²/4 + (x − xc)²) dm.
        let mut i_perp = 0.0;
        for k in 0..n {
            let (x, rho2, dv) = profile(k);
            i_perp += dv * (0.25 * rho2 + (x - xc) * (x - xc));
        }
        let m_union = density * v;
        let m = mass.unwrap_or(m_union);
        let s = m / v;
        Clump {
            offsets: xs.iter().map(|x| V3::new(x - xc, 0.0, 0.0)).collect(),
            radii: vec![r; xs.len()],
            mass: m,
            inertia: V3::new(i_ax * s, i_perp * s, i_perp * s),
        }
    }

    /// The seed's pellet: six spheres of diameter `d` spaced `(len − d)/5` so the clump keeps
    /// the measured length (READING.md). Mass is that of the measured pellet, a cylinder of
    /// `d × len` at the particle density, so that the bulk mass flow is in real kilograms;
    /// inertia is the union layout's, scaled to that mass.
    pub fn pellet(d: f64, len: f64, density: f64) -> Self {
        Clump::rod(d, len, density, SEED_SPHERES)
    }

    /// A rod of `spheres` (≥ 2) equal spheres of diameter `d` spanning `len`, spacing
    /// `(len − d)/(spheres − 1)`, with the mass of the measured `d × len` cylinder. More
    /// spheres make a smoother rod: the neck between neighbours has the radius
    /// `√(r² − (s/2)²)` (class A with six spheres: 0.79 mm against r = 1.6 mm).
    pub fn rod(d: f64, len: f64, density: f64, spheres: usize) -> Self {
        let n = spheres.max(2);
        let s = (len - d).max(0.0) / (n - 1) as f64;
        let xs: Vec<f64> = (0..n).map(|k| k as f64 * s).collect();
        let m = density * std::f64::consts::PI / 4.0 * d * d * len;
        Clump::collinear(&xs, d / 2.0, density, Some(m))
    }

    /// Largest distance from the centre of mass to a sphere surface.
    pub fn bounding_radius(&self) -> f64 {
        self.offsets
            .iter()
            .zip(&self.radii)
            .map(|(o, r)| o.norm() + r)
            .fold(0.0, f64::max)
    }
}

/// SplitMix64: a tiny, fully specified generator, so a seed gives the same case on every
/// platform and crate version (the rate table's provenance depends on it).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Spheres per pellet in the seed's model.
pub const SEED_SPHERES: usize = 6;

/// Depth of the groove between neighbouring spheres of a rod of `spheres` spheres of
/// diameter `d` spanning `len`, as a fraction of the sphere radius:
/// `1 − √(1 − (s/2r)²)` with spacing `s = (len − d)/(spheres − 1)` (1 when the spheres do not
/// overlap at all).
pub fn rod_groove(d: f64, len: f64, spheres: usize) -> f64 {
    let r = d / 2.0;
    let s = (len - d).max(0.0) / (spheres.max(2) - 1) as f64;
    let q = s / (2.0 * r);
    if q >= 1.0 {
        1.0
    } else {
        1.0 - (1.0 - q * q).sqrt()
    }
}

/// The fewest spheres (at least the seed's six) whose rod has grooves no deeper than
/// `max_groove` of the sphere radius: the resolution at which the sphere chain stands for
/// the smooth cylindrical pellet. With 10 %: class A (3.21 × 17.14 mm) needs 11 (six leave
/// grooves of 51 % of r), B and C keep six (grooves of 6 % and 5 %).
pub fn rod_spheres(d: f64, len: f64, max_groove: f64) -> usize {
    let mut n = SEED_SPHERES;
    while rod_groove(d, len, n) > max_groove && n < 200 {
        n += 1;
    }
    n
}

/// Draws a pellet of a class: d and L normal, truncated at ±3 SD.
pub fn draw_pellet(class: &PelletClass, rng: &mut Rng) -> Clump {
    draw_rod(class, rng, SEED_SPHERES)
}

/// As [`draw_pellet`] with `spheres` spheres per rod (same draws, so the same seed gives
/// the same pellet sizes whatever the sphere count).
pub fn draw_rod(class: &PelletClass, rng: &mut Rng, spheres: usize) -> Clump {
    let d = class.diameter_mean + class.diameter_sd * rng.normal().clamp(-3.0, 3.0);
    let l = class.length_mean + class.length_sd * rng.normal().clamp(-3.0, 3.0);
    Clump::rod(d, l.max(d), class.solid.density, spheres)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touching_spheres_inertia_matches_parallel_axis_sum() {
        // Non-overlapping spheres: the union is the plain sum, I_axis = Σ 2/5 m r²,
        // I_perp = Σ (2/5 m r² + m x²). Slice integration error budget 1e-4.
        let r = 1e-3;
        let xs: Vec<f64> = (0..6).map(|k| k as f64 * 2.0 * r).collect();
        let c = Clump::collinear(&xs, r, 1000.0, None);
        let ms = 1000.0 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!((c.mass / (6.0 * ms) - 1.0).abs() < 1e-4, "{}", c.mass);
        let i_ax = 6.0 * 0.4 * ms * r * r;
        let i_perp: f64 = xs
            .iter()
            .map(|x| 0.4 * ms * r * r + ms * (x - 5.0 * r).powi(2))
            .sum();
        assert!(
            (c.inertia.x / i_ax - 1.0).abs() < 1e-4,
            "{} {}",
            c.inertia.x,
            i_ax
        );
        assert!((c.inertia.y / i_perp - 1.0).abs() < 1e-4);
        assert!(c.offsets[0].x + 5.0 * r < 1e-12);
    }

    #[test]
    fn rods_keep_length_and_mass_and_approach_the_spherocylinder() {
        // Any sphere count keeps the measured length and the cylinder's mass.
        let (d, len, rho) = (3.2e-3, 17.1e-3, 1160.0);
        let m = rho * std::f64::consts::PI / 4.0 * d * d * len;
        for n in [2, 6, 11, 40] {
            let c = Clump::rod(d, len, rho, n);
            let ext = c
                .offsets
                .iter()
                .map(|o| o.x)
                .fold(f64::NEG_INFINITY, f64::max)
                - c.offsets.iter().map(|o| o.x).fold(f64::INFINITY, f64::min)
                + d;
            assert!((ext - len).abs() < 1e-12, "n = {n}: {ext}");
            assert!((c.mass / m - 1.0).abs() < 1e-12);
            assert_eq!(c.offsets.len(), n);
        }
        assert_eq!(Clump::pellet(d, len, rho), Clump::rod(d, len, rho, 6));
        // Many spheres: the union is a spherocylinder (cylinder of length len − d plus two
        // hemispheres). Its inertia ratio I_perp / I_axis, computed in closed form here,
        // must be met within 0.5 % (40 spheres leave ridges of height r − √(r² − (s/2)²),
        // 0.6 % of r, and the ratio moves by less than that).
        let (r, h) = (d / 2.0, len - d);
        let (vc, vs) = (
            std::f64::consts::PI * r * r * h,
            4.0 / 3.0 * std::f64::consts::PI * r.powi(3),
        );
        let i_ax = vc * r * r / 2.0 + vs * 0.4 * r * r;
        // Hemispheres: own moment 83/320 m r² about their centroid, centroid 3r/8 beyond the
        // cylinder end.
        let hemi = vs / 2.0;
        let i_perp = vc * (r * r / 4.0 + h * h / 12.0)
            + 2.0 * hemi * (83.0 / 320.0 * r * r + (h / 2.0 + 3.0 * r / 8.0).powi(2));
        let c = Clump::rod(d, len, rho, 40);
        let got = c.inertia.y / c.inertia.x;
        assert!(
            (got / (i_perp / i_ax) - 1.0).abs() < 5e-3,
            "{got} vs {}",
            i_perp / i_ax
        );
    }

    #[test]
    fn groove_rule_gives_eleven_spheres_for_class_a_and_six_for_b_and_c() {
        // Groove of the seed's A rod, by hand: s = (17.14 − 3.21)/5 = 2.786 mm, r = 1.605 mm,
        // 1 − √(1 − (1.393/1.605)²) = 0.503.
        assert!((rod_groove(3.21e-3, 17.14e-3, 6) - 0.503).abs() < 2e-3);
        assert_eq!(rod_spheres(3.21e-3, 17.14e-3, 0.10), 11);
        assert_eq!(rod_spheres(5.08e-3, 13.76e-3, 0.10), 6);
        assert_eq!(rod_spheres(6.50e-3, 16.37e-3, 0.10), 6);
        assert!(rod_groove(3.21e-3, 17.14e-3, 11) <= 0.10);
        assert!(rod_groove(3.21e-3, 17.14e-3, 10) > 0.10);
        // Touching or separate spheres: the groove is the whole radius.
        assert_eq!(rod_groove(1e-3, 10e-3, 2), 1.0);
    }

    #[test]
    fn coincident_spheres_count_once() {
        let c = Clump::collinear(&[0.0, 0.0], 1e-3, 1000.0, None);
        let s = Clump::sphere(1e-3, 1000.0);
        assert!((c.mass / s.mass - 1.0).abs() < 1e-4);
        assert!((c.inertia.y / s.inertia.y - 1.0).abs() < 1e-4);
    }

    #[test]
    fn seed_pellet_keeps_length_and_mass() {
        let p = Clump::pellet(3.21e-3, 17.14e-3, 1160.0);
        let span = p.offsets[5].x - p.offsets[0].x + 3.21e-3;
        assert!((span - 17.14e-3).abs() < 1e-12);
        let m = 1160.0 * std::f64::consts::PI / 4.0 * 3.21e-3f64.powi(2) * 17.14e-3;
        assert!((p.mass - m).abs() < 1e-15);
        // A long pellet: axial inertia well below the transverse one, both positive.
        assert!(p.inertia.x > 0.0 && p.inertia.y > 10.0 * p.inertia.x);
    }
}
