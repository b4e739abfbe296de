//! The scene's clip depth: the near and far planes shared by the meshes
//! (mesh.wgsl's clip w = Z) and the dots (pattern.wgsl's depth-tested
//! quads), so that a dot and the plate under it get the same depth.

/// Depth range of the scene, metres (z_ndc = A − B / Z).
pub(crate) const NEAR: f64 = 0.05;
pub(crate) const FAR: f64 = 50.0;

/// (A, B) of z_ndc = A − B / Z.
pub(crate) fn depth_coefficients() -> (f64, f64) {
    (FAR / (FAR - NEAR), FAR * NEAR / (FAR - NEAR))
}
