//! Triangle-mesh walls: closest-point queries, STL import (ASCII and binary), prescribed
//! translation (the lifting baffle) and rotation (the rotating drum), and parametric
//! generators for the seed's stock bin, the LIGGGHTS wedge benchmark and the drum.

use crate::{DemError, V3};

/// One wall triangle with its unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle {
    pub a: V3,
    pub b: V3,
    pub c: V3,
    pub n: V3,
}

/// Where on a triangle the closest point lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    Face,
    Edge,
    Vertex,
}

impl Triangle {
    pub fn new(a: V3, b: V3, c: V3) -> Option<Self> {
        let n = (b - a).cross(&(c - a));
        let l = n.norm();
        (l > 1e-18).then(|| Triangle { a, b, c, n: n / l })
    }

    /// Closest point to `p` and the feature it lies on (Ericson, Real-Time Collision Detection).
    pub fn closest(&self, p: &V3) -> (V3, Feature) {
        let (a, b, c) = (self.a, self.b, self.c);
        let ab = b - a;
        let ac = c - a;
        let ap = p - a;
        let d1 = ab.dot(&ap);
        let d2 = ac.dot(&ap);
        if d1 <= 0.0 && d2 <= 0.0 {
            return (a, Feature::Vertex);
        }
        let bp = p - b;
        let d3 = ab.dot(&bp);
        let d4 = ac.dot(&bp);
        if d3 >= 0.0 && d4 <= d3 {
            return (b, Feature::Vertex);
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            let v = d1 / (d1 - d3);
            return (a + ab * v, Feature::Edge);
        }
        let cp = p - c;
        let d5 = ab.dot(&cp);
        let d6 = ac.dot(&cp);
        if d6 >= 0.0 && d5 <= d6 {
            return (c, Feature::Vertex);
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            let w = d2 / (d2 - d6);
            return (a + ac * w, Feature::Edge);
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
            return (b + (c - b) * w, Feature::Edge);
        }
        let denom = 1.0 / (va + vb + vc);
        let v = vb * denom;
        let w = vc * denom;
        (a + ab * v + ac * w, Feature::Face)
    }

    fn translated(&self, d: &V3) -> Triangle {
        Triangle {
            a: self.a + d,
            b: self.b + d,
            c: self.c + d,
            n: self.n,
        }
    }
}

/// Prescribed translation of a mesh: `offset(t) = dir · lift · ramp((t − start)/duration)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lift {
    pub start: f64,
    pub duration: f64,
    pub distance: f64,
    pub dir: V3,
}

impl Lift {
    pub fn offset(&self, t: f64) -> V3 {
        let s = if self.duration <= 0.0 {
            if t >= self.start { 1.0 } else { 0.0 }
        } else {
            ((t - self.start) / self.duration).clamp(0.0, 1.0)
        };
        self.dir * (self.distance * s)
    }
    pub fn velocity(&self, t: f64) -> V3 {
        if self.duration > 0.0 && t >= self.start && t < self.start + self.duration {
            self.dir * (self.distance / self.duration)
        } else {
            V3::zeros()
        }
    }
}

/// Prescribed rotation of a mesh about a fixed axis at a constant rate from `start`:
/// the angle is `rate · (t − start)` after `start` and 0 before.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spin {
    /// A point on the axis.
    pub centre: V3,
    /// Unit direction of the axis (the rotation is right-handed about it).
    pub axis: V3,
    /// Angular speed, rad/s.
    pub rate: f64,
    pub start: f64,
}

impl Spin {
    pub fn angle(&self, t: f64) -> f64 {
        self.rate * (t - self.start).max(0.0)
    }
    /// Angular velocity vector at `t`.
    pub fn omega(&self, t: f64) -> V3 {
        if t >= self.start {
            self.axis * self.rate
        } else {
            V3::zeros()
        }
    }
}

/// A wall: triangles in their reference position plus an optional lift or spin.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    pub name: String,
    pub tris: Vec<Triangle>,
    pub lift: Option<Lift>,
    /// Rotation about a fixed axis (the drum); a mesh has a lift or a spin, not both.
    pub spin: Option<Spin>,
    /// Current triangles (reference + offset, or rotated), refreshed each step.
    pub current: Vec<Triangle>,
    /// Current translational velocity of the wall.
    pub velocity: V3,
    /// Current angular velocity about the spin's axis (zero without a spin).
    pub omega: V3,
    /// Index (triangle · 3 + vertex) of the reference vertex farthest from the spin's axis:
    /// its displacement bounds every vertex's, so the neighbour lists' rebuild test watches it.
    probe: usize,
}

impl Mesh {
    pub fn new(name: &str, tris: Vec<Triangle>) -> Self {
        Mesh {
            name: name.to_string(),
            current: tris.clone(),
            tris,
            lift: None,
            spin: None,
            velocity: V3::zeros(),
            omega: V3::zeros(),
            probe: 0,
        }
    }

    /// Sets the mesh spinning (see [`Spin`]); the axis is normalised. Refused for a mesh
    /// that also has a lift, or a zero axis.
    pub fn set_spin(&mut self, mut spin: Spin) -> Result<(), DemError> {
        let l = spin.axis.norm();
        if self.lift.is_some() || !(l > 0.0 && l.is_finite() && spin.rate.is_finite()) {
            return Err(DemError::Config(format!(
                "mesh {}: a spin needs a finite non-zero axis, a finite rate and no lift",
                self.name
            )));
        }
        spin.axis /= l;
        let dist = |v: &V3| {
            let r = v - spin.centre;
            (r - spin.axis * r.dot(&spin.axis)).norm()
        };
        self.probe = (0..3 * self.tris.len())
            .max_by(|&i, &j| dist(&self.vertex(i)).total_cmp(&dist(&self.vertex(j))))
            .unwrap_or(0);
        self.spin = Some(spin);
        Ok(())
    }

    fn vertex(&self, i: usize) -> V3 {
        let t = &self.tris[i / 3];
        [t.a, t.b, t.c][i % 3]
    }

    /// The current position of the vertex whose displacement bounds every vertex's (the
    /// first vertex for a translated mesh), or None for an empty mesh.
    pub fn probe(&self) -> Option<V3> {
        let t = self.current.get(self.probe / 3)?;
        Some([t.a, t.b, t.c][self.probe % 3])
    }

    /// Velocity of the wall's surface at the point `q`.
    pub fn velocity_at(&self, q: &V3) -> V3 {
        match &self.spin {
            Some(s) => self.velocity + self.omega.cross(&(q - s.centre)),
            None => self.velocity,
        }
    }

    /// A planar quad a-b-c-d (two triangles, normal by the right-hand rule of a, b, c).
    pub fn quad(name: &str, a: V3, b: V3, c: V3, d: V3) -> Self {
        let tris = [Triangle::new(a, b, c), Triangle::new(a, c, d)]
            .into_iter()
            .flatten()
            .collect();
        Mesh::new(name, tris)
    }

    /// Updates the current position for time `t`.
    pub fn update(&mut self, t: f64) {
        if let Some(s) = self.spin {
            let rot = nalgebra::Rotation3::from_axis_angle(
                &nalgebra::Unit::new_unchecked(s.axis),
                s.angle(t),
            );
            self.omega = s.omega(t);
            for (c, r) in self.current.iter_mut().zip(&self.tris) {
                let m = |v: &V3| s.centre + rot * (v - s.centre);
                *c = Triangle {
                    a: m(&r.a),
                    b: m(&r.b),
                    c: m(&r.c),
                    n: rot * r.n,
                };
            }
        } else if let Some(l) = self.lift {
            let d = l.offset(t);
            self.velocity = l.velocity(t);
            for (c, r) in self.current.iter_mut().zip(&self.tris) {
                *c = r.translated(&d);
            }
        }
    }

    /// Reads an STL file (binary or ASCII), scaling coordinates by `scale` (e.g. 1e-3 for mm).
    pub fn from_stl(path: &std::path::Path, scale: f64) -> Result<Mesh, DemError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| DemError::Io {
            path: p.clone(),
            source,
        })?;
        let tris =
            parse_stl(&bytes, scale).map_err(|problem| DemError::Stl { path: p, problem })?;
        Ok(Mesh::new(
            &path
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default(),
            tris,
        ))
    }
}

/// Parses STL bytes into triangles; degenerate facets are dropped.
///
/// ASCII: every `facet` holds one `outer loop` of exactly three `vertex` lines closed by
/// `endloop` and then `endfacet`; anything else (a vertex outside a loop, a loop of two or
/// four vertices, a missing `endloop` or `endfacet`, a facet left open at the end) is an
/// error naming its line. Binary: the file must be exactly the 84-byte header and count plus
/// 50 bytes per declared facet.
pub fn parse_stl(bytes: &[u8], scale: f64) -> Result<Vec<Triangle>, String> {
    // Some CAD programs start a binary file's header with "solid" too: a file whose size is
    // exactly what its binary facet count declares is binary.
    let binary_size = bytes.len() >= 84
        && u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize * 50 + 84
            == bytes.len();
    let is_ascii = !binary_size
        && bytes.starts_with(b"solid")
        && std::str::from_utf8(bytes)
            .map(|s| s.contains("facet"))
            .unwrap_or(false);
    let out = if is_ascii {
        let text = std::str::from_utf8(bytes).map_err(|e| e.to_string())?;
        parse_ascii_stl(text, scale)?
    } else {
        parse_binary_stl(bytes, scale)?
    };
    if out.is_empty() {
        return Err("no non-degenerate facets".into());
    }
    Ok(out)
}

/// The ASCII STL's facets (see [`parse_stl`]); line numbers from 1.
fn parse_ascii_stl(text: &str, scale: f64) -> Result<Vec<Triangle>, String> {
    let mut out = Vec::new();
    // Line of the open `facet`, whether it has had its loop, line of the open `outer loop`,
    // and the loop's vertices so far.
    let mut facet: Option<usize> = None;
    let mut looped = false;
    let mut outer: Option<usize> = None;
    let mut verts: Vec<V3> = Vec::with_capacity(3);
    for (ln, line) in text.lines().enumerate() {
        let ln = ln + 1;
        let mut w = line.split_whitespace();
        let Some(key) = w.next() else { continue };
        match key {
            "facet" => {
                if let Some(f) = facet {
                    return Err(format!(
                        "line {ln}: facet inside the facet of line {f} (no endfacet)"
                    ));
                }
                facet = Some(ln);
                looped = false;
            }
            "outer" => {
                if w.next() != Some("loop") {
                    return Err(format!("line {ln}: `outer` not followed by `loop`"));
                }
                let Some(f) = facet else {
                    return Err(format!("line {ln}: outer loop outside a facet"));
                };
                if let Some(o) = outer {
                    return Err(format!(
                        "line {ln}: outer loop inside the loop of line {o} (no endloop)"
                    ));
                }
                if looped {
                    return Err(format!(
                        "line {ln}: a second outer loop in the facet of line {f} (a facet has one)"
                    ));
                }
                outer = Some(ln);
                verts.clear();
            }
            "vertex" => {
                let Some(o) = outer else {
                    return Err(format!(
                        "line {ln}: vertex outside an outer loop ... endloop"
                    ));
                };
                if verts.len() == 3 {
                    return Err(format!(
                        "line {ln}: a fourth vertex in the loop of line {o} (a facet has exactly 3)"
                    ));
                }
                let mut v = [0.0; 3];
                for (k, x) in v.iter_mut().enumerate() {
                    let s = w
                        .next()
                        .ok_or_else(|| format!("line {ln}: vertex needs 3 coordinates"))?;
                    *x = s
                        .parse::<f64>()
                        .map_err(|e| format!("line {ln}: coordinate {}: {e}", k + 1))?;
                }
                if let Some(x) = w.next() {
                    return Err(format!(
                        "line {ln}: vertex has more than 3 coordinates ({x:?} after the third)"
                    ));
                }
                verts.push(V3::new(v[0], v[1], v[2]) * scale);
            }
            "endloop" => {
                let Some(o) = outer else {
                    return Err(format!("line {ln}: endloop without an outer loop"));
                };
                if verts.len() != 3 {
                    return Err(format!(
                        "line {ln}: the loop of line {o} has {} vertices (a facet has exactly 3)",
                        verts.len()
                    ));
                }
                if let Some(t) = Triangle::new(verts[0], verts[1], verts[2]) {
                    out.push(t);
                }
                outer = None;
                looped = true;
            }
            "endfacet" => {
                let Some(f) = facet else {
                    return Err(format!("line {ln}: endfacet without a facet"));
                };
                if let Some(o) = outer {
                    return Err(format!(
                        "line {ln}: endfacet before the endloop of the loop of line {o}"
                    ));
                }
                if !looped {
                    return Err(format!(
                        "line {ln}: the facet of line {f} has no outer loop"
                    ));
                }
                facet = None;
            }
            "endsolid" | "solid" => {
                if let Some(f) = facet {
                    return Err(format!(
                        "line {ln}: {key} inside the facet of line {f} (no endfacet)"
                    ));
                }
            }
            _ => {}
        }
    }
    if let Some(f) = facet {
        return Err(format!(
            "the facet of line {f} is not closed (no {}endfacet) at the end of the file",
            if outer.is_some() { "endloop or " } else { "" }
        ));
    }
    Ok(out)
}

/// The binary STL's facets (see [`parse_stl`]).
fn parse_binary_stl(bytes: &[u8], scale: f64) -> Result<Vec<Triangle>, String> {
    if bytes.len() < 84 {
        return Err(format!(
            "binary STL shorter than its 84-byte header ({} bytes)",
            bytes.len()
        ));
    }
    let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
    let want = 50usize.checked_mul(n).and_then(|b| b.checked_add(84));
    if want != Some(bytes.len()) {
        return Err(format!(
            "binary STL declares {n} facets, which take 84 + 50 × {n} = {} bytes, but the file holds {} bytes",
            84 + 50 * n as u128,
            bytes.len()
        ));
    }
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let base = 84 + 50 * i + 12;
        let f = |k: usize| {
            let o = base + 4 * k;
            f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]) as f64
        };
        let v = |j: usize| V3::new(f(3 * j), f(3 * j + 1), f(3 * j + 2)) * scale;
        if let Some(t) = Triangle::new(v(0), v(1), v(2)) {
            out.push(t);
        }
    }
    Ok(out)
}

/// The stock bin of the seed (READING.md), as a periodic slice along x (the trough length).
///
/// Coordinates: y across the bin (0 at the short wall, `width` at the long wall), z up with
/// z = 0 at the low end of the floor. The floor falls `width·cot θ` from the short wall to
/// the long wall; the long wall is a baffle plate that lifts to open a slot of height μ.
/// `trunc_width` < `width` replaces the upper part of the floor by a vertical wall at
/// `y = width − trunc_width` (the representative case). Walls span x ∈ [−pad, len + pad].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BinGeometry {
    pub slope_deg: f64,
    pub width: f64,
    pub short_wall: f64,
    pub trunc_width: f64,
    /// Floor continues this far beyond the gate before the pellets fall off.
    pub apron: f64,
}

impl BinGeometry {
    /// The seed's bin: width 250 mm, short wall 200 mm, θ from the vertical.
    pub fn seed(slope_deg: f64) -> Self {
        BinGeometry {
            slope_deg,
            width: 0.25,
            short_wall: 0.2,
            trunc_width: 0.25,
            apron: 0.0,
        }
    }
    /// Floor drop over the full width: 250·cot θ.
    pub fn floor_drop(&self) -> f64 {
        self.width / self.slope_deg.to_radians().tan()
    }
    /// Long wall height L = 250/tan θ + 200.
    pub fn long_wall(&self) -> f64 {
        self.floor_drop() + self.short_wall
    }
    /// Floor height at y.
    pub fn floor_z(&self, y: f64) -> f64 {
        (self.width - y) * self.floor_drop() / self.width
    }
    /// Distance of the point (y, z) above the floor's plane, measured along its normal
    /// (negative below it).
    pub fn above_floor(&self, y: f64, z: f64) -> f64 {
        let k = self.floor_drop() / self.width;
        (z - self.floor_z(y)) / (1.0 + k * k).sqrt()
    }
    /// y of the back wall (short wall, or the truncation wall).
    pub fn back_y(&self) -> f64 {
        self.width - self.trunc_width.min(self.width)
    }

    /// Fixed walls (floor, apron, back wall) and the baffle, x ∈ [x0, x1].
    pub fn meshes(&self, x0: f64, x1: f64) -> (Mesh, Mesh) {
        let top = self.long_wall();
        let yb = self.back_y();
        let zb = self.floor_z(yb);
        let w = self.width;
        let p = V3::new;
        let mut fixed = Vec::new();
        // Floor (normal up-ish): from the back wall down to the gate.
        fixed.extend(
            Mesh::quad(
                "floor",
                p(x0, yb, zb),
                p(x1, yb, zb),
                p(x1, w, 0.0),
                p(x0, w, 0.0),
            )
            .tris,
        );
        // Apron: horizontal lip past the gate.
        fixed.extend(
            Mesh::quad(
                "apron",
                p(x0, w, 0.0),
                p(x1, w, 0.0),
                p(x1, w + self.apron, 0.0),
                p(x0, w + self.apron, 0.0),
            )
            .tris,
        );
        // Back wall (normal +y).
        fixed.extend(
            Mesh::quad(
                "back",
                p(x0, yb, zb),
                p(x0, yb, top),
                p(x1, yb, top),
                p(x1, yb, zb),
            )
            .tris,
        );
        let mut m = Mesh::new("bin", fixed);
        for t in &mut m.tris {
            // Orient every fixed wall's normal towards the bin interior (the normal is only
            // used for bookkeeping; contact normals come from closest points).
            if t.n.dot(&V3::new(
                0.0,
                (w - yb) * 0.5 - (t.a.y - yb),
                top * 0.5 - t.a.z,
            )) < 0.0
            {
                t.n = -t.n;
            }
        }
        m.current = m.tris.clone();
        (m, self.baffle(x0, x1, top))
    }

    /// The baffle plate in the gate plane y = `width`, from the gate floor z = 0 up to
    /// `top`, x ∈ [x0, x1] (in its closed position; it lifts along +z).
    pub fn baffle(&self, x0: f64, x1: f64, top: f64) -> Mesh {
        let p = V3::new;
        let w = self.width;
        Mesh::quad(
            "baffle",
            p(x0, w, 0.0),
            p(x0, w, top),
            p(x1, w, top),
            p(x1, w, 0.0),
        )
    }
}

/// The LIGGGHTS benchmark wedge: two planes `wall_deg` from horizontal meeting a slot of
/// width `slot` (along x) and length `depth` (along y) at z = 0, flat end walls at y = 0 and
/// y = depth, walls up to `height`. Returns (walls, gate) where the gate closes the slot.
pub fn wedge(slot: f64, depth: f64, wall_deg: f64, height: f64) -> (Mesh, Mesh) {
    let p = V3::new;
    let run = height / wall_deg.to_radians().tan();
    let (xl, xr) = (-slot / 2.0, slot / 2.0);
    let mut tris = Vec::new();
    tris.extend(
        Mesh::quad(
            "left",
            p(xl, 0.0, 0.0),
            p(xl, depth, 0.0),
            p(xl - run, depth, height),
            p(xl - run, 0.0, height),
        )
        .tris,
    );
    tris.extend(
        Mesh::quad(
            "right",
            p(xr, 0.0, 0.0),
            p(xr - 0.0 + run, 0.0, height),
            p(xr + run, depth, height),
            p(xr, depth, 0.0),
        )
        .tris,
    );
    for y in [0.0, depth] {
        tris.extend(
            Mesh::quad(
                "end",
                p(xl - run, y, height),
                p(xr + run, y, height),
                p(xr, y, 0.0),
                p(xl, y, 0.0),
            )
            .tris,
        );
    }
    let gate = Mesh::quad(
        "gate",
        p(xl, 0.0, 0.0),
        p(xr, 0.0, 0.0),
        p(xr, depth, 0.0),
        p(xl, depth, 0.0),
    );
    (Mesh::new("wedge", tris), gate)
}

/// The rotating drum's wall: a cylinder of `radius` about the axis through `centre` along
/// x, from `x0` to `x1`, as `facets` flat quads with their normals towards the axis, and
/// `lifters` radial plates `lifter_height` high on its inside, evenly spaced (the first at
/// the bottom). One mesh, so a [`Spin`] turns the lifters with the wall.
pub fn drum(
    centre: V3,
    radius: f64,
    x0: f64,
    x1: f64,
    facets: usize,
    lifters: usize,
    lifter_height: f64,
) -> Mesh {
    // The quad along x between the points at (radius r, angle φ from the bottom) of the
    // cross-section.
    let strip = |(r0, f0): (f64, f64), (r1, f1): (f64, f64)| {
        let at = |x: f64, r: f64, phi: f64| {
            V3::new(x, centre.y + r * phi.sin(), centre.z - r * phi.cos())
        };
        Mesh::quad(
            "",
            at(x0, r0, f0),
            at(x1, r0, f0),
            at(x1, r1, f1),
            at(x0, r1, f1),
        )
        .tris
    };
    let step = std::f64::consts::TAU / facets.max(3) as f64;
    let mut tris = Vec::new();
    for k in 0..facets.max(3) {
        tris.extend(strip(
            (radius, k as f64 * step),
            (radius, (k + 1) as f64 * step),
        ));
    }
    if lifter_height > 0.0 {
        for k in 0..lifters {
            let phi = k as f64 * std::f64::consts::TAU / lifters as f64;
            tris.extend(strip((radius, phi), (radius - lifter_height, phi)));
        }
    }
    Mesh::new("drum", tris)
}

/// Writes triangles as ASCII STL (for handing the same walls to LIGGGHTS).
pub fn write_stl(path: &std::path::Path, name: &str, tris: &[Triangle]) -> Result<(), DemError> {
    use std::fmt::Write;
    let mut s = format!("solid {name}\n");
    for t in tris {
        let _ = writeln!(
            s,
            "facet normal {:e} {:e} {:e}\nouter loop",
            t.n.x, t.n.y, t.n.z
        );
        for v in [t.a, t.b, t.c] {
            let _ = writeln!(s, "vertex {:.9e} {:.9e} {:.9e}", v.x, v.y, v.z);
        }
        s.push_str("endloop\nendfacet\n");
    }
    let _ = writeln!(s, "endsolid {name}");
    std::fs::write(path, s).map_err(|source| DemError::Write {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spinning_drum_turns_rigidly_and_its_surface_velocity_is_the_rotations() {
        let c = V3::new(0.0, 0.0, 0.1);
        let mut m = drum(c, 0.1, 0.0, 0.05, 24, 4, 0.01);
        assert_eq!(m.tris.len(), 2 * (24 + 4));
        // Every facet's normal points towards the axis.
        for t in &m.tris[..48] {
            let mid = (t.a + t.b + t.c) / 3.0;
            assert!(t.n.dot(&(c - mid)) > 0.0, "{t:?}");
        }
        let rate = 2.0;
        m.set_spin(Spin {
            centre: c,
            axis: V3::new(2.0, 0.0, 0.0),
            rate,
            start: 0.1,
        })
        .unwrap();
        // The probe is a vertex on the cylinder (the lifters' inner edges are nearer the axis).
        let r0 = m.probe().unwrap() - c;
        assert!((r0.y.hypot(r0.z) - 0.1).abs() < 1e-12);
        m.update(0.05);
        assert_eq!(m.current, m.tris, "no turn before the start");
        assert_eq!(m.velocity_at(&V3::new(0.0, 0.0, 0.0)), V3::zeros());
        let (t1, dt) = (0.3, 1e-6);
        m.update(t1);
        let before = m.current.clone();
        // The bottom point moves along +y at ω R (right-handed about +x).
        let v = m.velocity_at(&V3::new(0.01, 0.0, 0.0));
        assert!((v - V3::new(0.0, rate * 0.1, 0.0)).norm() < 1e-12, "{v}");
        m.update(t1 + dt);
        for (a, b) in before.iter().zip(&m.current) {
            // Rigid: the finite-difference velocity of each vertex is ω × r at that vertex.
            for (p, q) in [(a.a, b.a), (a.b, b.b), (a.c, b.c)] {
                let fd = (q - p) / dt;
                assert!((fd - m.velocity_at(&p)).norm() < 1e-6 * rate * 0.1 + 1e-9);
            }
            assert!((a.n.norm() - 1.0).abs() < 1e-12 && (b.n - a.n).norm() < 1e-5);
        }
        // A spin on a lifted mesh, or about no axis, is refused.
        let mut lifted = Mesh::quad("q", c, c + V3::x(), c + V3::y(), c - V3::x());
        lifted.lift = Some(Lift {
            start: 0.0,
            duration: 1.0,
            distance: 0.1,
            dir: V3::z(),
        });
        let spin = Spin {
            centre: c,
            axis: V3::x(),
            rate,
            start: 0.0,
        };
        assert!(lifted.set_spin(spin).is_err());
        let mut plain = Mesh::quad("q", c, c + V3::x(), c + V3::y(), c - V3::x());
        assert!(
            plain
                .set_spin(Spin {
                    axis: V3::zeros(),
                    ..spin
                })
                .is_err()
        );
    }

    #[test]
    fn closest_point_features() {
        let t = Triangle::new(V3::zeros(), V3::new(1.0, 0.0, 0.0), V3::new(0.0, 1.0, 0.0)).unwrap();
        let (q, f) = t.closest(&V3::new(0.2, 0.2, 1.0));
        assert_eq!(f, Feature::Face);
        assert!((q - V3::new(0.2, 0.2, 0.0)).norm() < 1e-15);
        assert_eq!(t.closest(&V3::new(0.5, -1.0, 0.3)).1, Feature::Edge);
        assert_eq!(t.closest(&V3::new(-1.0, -1.0, 0.0)).1, Feature::Vertex);
    }

    #[test]
    fn seed_bin_long_wall_matches_reading_notes() {
        // READING.md: L = 250/tan θ + 200 runs from 344.34 mm (60°) down to 316 mm (65°);
        // check both ends.
        let l60 = BinGeometry::seed(60.0).long_wall();
        let l65 = BinGeometry::seed(65.0).long_wall();
        assert!((l60 - 0.34434).abs() < 1e-4, "{l60}");
        assert!((l65 - 0.31658).abs() < 1e-4, "{l65}");
    }

    #[test]
    fn stl_ascii_and_binary_agree_and_errors_are_clear() {
        let ascii = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n";
        let a = parse_stl(ascii.as_bytes(), 1e-3).unwrap();
        let mut bin = vec![0u8; 80];
        bin.extend(1u32.to_le_bytes());
        for v in [
            0.0f32, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ] {
            bin.extend(v.to_le_bytes());
        }
        bin.extend([0u8, 0]);
        let b = parse_stl(&bin, 1e-3).unwrap();
        assert_eq!(a.len(), 1);
        assert!((a[0].b - b[0].b).norm() < 1e-12);
        let e = parse_stl(b"solid x\nfacet\nouter loop\nvertex 0 0 q\n", 1.0).unwrap_err();
        assert!(e.contains("line 4: coordinate 3"), "{e}");
        assert!(
            parse_stl(&bin[..100], 1.0)
                .unwrap_err()
                .contains("declares 1 facets")
        );
    }

    #[test]
    fn a_binary_file_whose_header_starts_with_solid_is_read_as_binary() {
        // A header "solid facet ..." and one facet whose every byte is ASCII, so that the
        // whole file is valid UTF-8 holding "facet", as an ASCII file would.
        let a = f32::from_bits(0x3f20_2020); // 0.6255
        let b = f32::from_bits(0x3e20_2020); // 0.1564
        let mut bin = b"solid facet by a CAD export".to_vec();
        bin.resize(80, b' ');
        bin.extend_from_slice(&1u32.to_le_bytes());
        for x in [0.0f32, 0.0, 0.0, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0, b, 0.0] {
            bin.extend_from_slice(&x.to_le_bytes());
        }
        bin.extend_from_slice(&[0, 0]);
        assert!(std::str::from_utf8(&bin).is_ok());
        let t = parse_stl(&bin, 1.0).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(t.len(), 1);
        assert!((t[0].b.x - a as f64).abs() < 1e-7, "{:?}", t[0]);
    }

    #[test]
    fn a_vertex_with_a_fourth_coordinate_is_refused_with_its_line() {
        let e = parse_stl(
            b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0 7\n",
            1.0,
        )
        .unwrap_err();
        assert!(e.contains("line 5") && e.contains("more than 3"), "{e}");
    }

    /// An ASCII STL of the facets, each given as its vertex lines; `extra` goes between the
    /// last vertex and `endloop` of the facet it is paired with.
    fn ascii(facets: &[&[&str]]) -> String {
        let mut s = String::from("solid t\n");
        for f in facets {
            s += "  facet normal 0 0 1\n    outer loop\n";
            for v in *f {
                s += &format!("      vertex {v}\n");
            }
            s += "    endloop\n  endfacet\n";
        }
        s + "endsolid t\n"
    }

    const A: &str = "0 0 0";
    const B: &str = "1 0 0";
    const C: &str = "0 1 0";
    const D: &str = "1 1 0";

    #[test]
    fn ascii_stl_facets_need_exactly_three_vertices_in_their_loop() {
        // The reviewer's shifted.stl: a 2-vertex facet and a 4-vertex facet used to make two
        // triangles from vertices of different facets.
        let two_then_four = ascii(&[&[A, B], &[A, B, C, D]]);
        let e = parse_stl(two_then_four.as_bytes(), 1.0).unwrap_err();
        // solid, facet, outer loop, vertex, vertex, endloop: line 6.
        assert!(
            e.contains("line 6") && e.contains("the loop of line 3 has 2 vertices"),
            "{e}"
        );
        let four = ascii(&[&[A, B, C], &[A, B, C, D]]);
        let e = parse_stl(four.as_bytes(), 1.0).unwrap_err();
        assert!(e.contains("line 14") && e.contains("fourth vertex"), "{e}");
        // A vertex missing in the middle of the file (dropmid.stl) is found at its facet,
        // not at the end of the file.
        let mid = ascii(&[&[A, B, C], &[A, B], &[A, C, D]]);
        let e = parse_stl(mid.as_bytes(), 1.0).unwrap_err();
        assert!(e.contains("line 13") && !e.contains("end of file"), "{e}");
        // A loop without endloop (noendloop.stl), a vertex outside a loop, a facet left
        // open at the end of the file.
        let no_endloop = ascii(&[&[A, B, C]]).replace("    endloop\n", "");
        let e = parse_stl(no_endloop.as_bytes(), 1.0).unwrap_err();
        assert!(
            e.contains("line 7: endfacet before the endloop of the loop of line 3"),
            "{e}"
        );
        let loose = "solid t\nfacet normal 0 0 1\nvertex 0 0 0\nendfacet\nendsolid t\n";
        let e = parse_stl(loose.as_bytes(), 1.0).unwrap_err();
        assert!(e.contains("line 3: vertex outside an outer loop"), "{e}");
        let open = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n";
        let e = parse_stl(open.as_bytes(), 1.0).unwrap_err();
        assert!(e.contains("facet of line 2 is not closed"), "{e}");
        // Well-formed facets still parse, in order, scaled.
        let good = ascii(&[&[A, B, C], &[B, D, C]]);
        let t = parse_stl(good.as_bytes(), 1e-3).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[1].b, V3::new(1e-3, 1e-3, 0.0));
    }

    #[test]
    fn a_binary_stl_must_be_exactly_as_long_as_its_facet_count_says() {
        // Four facets' bytes under counts of 4 (the reviewer's bin_good.stl), 2
        // (bin_fewer.stl: the rest used to be dropped silently), 10 (bin_toomany.stl) and 0.
        let file = |count: u32| {
            let mut b = b"solid exported by CAD".to_vec();
            b.resize(80, b' ');
            b.extend(count.to_le_bytes());
            for k in 0..4 {
                let z = k as f32;
                for v in [0.0f32, 0.0, 1.0, 0.0, 0.0, z, 1.0, 0.0, z, 0.0, 1.0, z] {
                    b.extend(v.to_le_bytes());
                }
                b.extend([0u8, 0]);
            }
            b
        };
        assert_eq!(file(4).len(), 284);
        assert_eq!(parse_stl(&file(4), 1.0).unwrap().len(), 4);
        for (count, want) in [(2, 184), (10, 584), (0, 84)] {
            let e = parse_stl(&file(count), 1.0).unwrap_err();
            assert!(
                e.contains(&format!("declares {count} facets"))
                    && e.contains(&format!("= {want} bytes"))
                    && e.contains("holds 284 bytes"),
                "{e}"
            );
        }
    }
}
