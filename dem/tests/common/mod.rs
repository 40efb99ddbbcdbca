//! Set-up shared by the dem physics test binaries.

use dem::V3;
use dem::mesh::Mesh;

/// A horizontal square floor at z = 0, its normal up, `half` m from the origin to each side.
pub fn floor_mesh(half: f64) -> Mesh {
    let p = V3::new;
    Mesh::quad(
        "floor",
        p(-half, -half, 0.0),
        p(half, -half, 0.0),
        p(half, half, 0.0),
        p(-half, half, 0.0),
    )
}
