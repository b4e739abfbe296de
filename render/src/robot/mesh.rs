//! The scene's meshes, projected on the CPU: the plate, the platform, the
//! base and the rods (legs, arms, forearms) as triangles in clip
//! coordinates (mesh.wgsl), drawn only where they face the camera, and with
//! an ideal lens without the parts the platform provably hides.

use jointfree_scene::Camera;
use nalgebra::{Isometry3, Point3, Vector3};

use super::{RobotLook, Slab, Solids};
use crate::clip::{depth_coefficients, NEAR};
use crate::PatternLook;

/// One mesh vertex as mesh.wgsl takes it: clip coordinates and grey level.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct MeshVertex {
    clip: [f32; 4],
    level: f32,
}

fn basis(axis: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if axis.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let u = axis.cross(&helper).normalize();
    (u, axis.cross(&u))
}

/// Sides of the polygons inscribed in the slabs' discs and the legs' circles.
const SLAB_SIDES: usize = 48;
const LEG_SIDES: usize = 16;

/// The vertex directions of an n-gon inscribed in a unit circle about an
/// axis: what the meshes and the culling's vertex lists both use.
struct Ring {
    u: Vector3<f64>,
    v: Vector3<f64>,
    n: usize,
}

impl Ring {
    fn new(axis: &Vector3<f64>, n: usize) -> Self {
        let (u, v) = basis(axis);
        Self { u, v, n }
    }

    /// Unit direction of vertex k.
    fn dir(&self, k: usize) -> Vector3<f64> {
        let t = 2.0 * std::f64::consts::PI * k as f64 / self.n as f64;
        self.u * t.cos() + self.v * t.sin()
    }
}

/// Every vertex of the slab's mesh but the faces' centres (which lie
/// inside their hull).
fn slab_vertices(s: &Slab) -> Vec<Vector3<f64>> {
    let ring = Ring::new(&s.axis, SLAB_SIDES);
    (0..SLAB_SIDES).flat_map(|k| [s.lo, s.hi].map(|off| s.centre + s.axis * off + ring.dir(k) * s.radius)).collect()
}

/// Every vertex of the mesh of the leg from a to b.
fn cylinder_vertices(a: &Vector3<f64>, b: &Vector3<f64>, radius: f64) -> Vec<Vector3<f64>> {
    let ring = Ring::new(&(b - a).normalize(), LEG_SIDES);
    (0..LEG_SIDES).flat_map(|k| [a, b].map(|c| c + ring.dir(k) * radius)).collect()
}

/// The camera-facing disc face of a slab, as an occluder: what lies
/// behind it need not be drawn.
struct Occluder {
    centre: Vector3<f64>,
    /// Unit normal towards the camera's side.
    normal: Vector3<f64>,
    /// Radius of the circle inscribed in the drawn polygon.
    inner_radius: f64,
}

impl Occluder {
    /// Margin of the tests, metres: far beyond the rasteriser's snapping
    /// (1/256 px) and the depth buffer's resolution at any distance the
    /// scene uses.
    const MARGIN: f64 = 1e-3;

    /// The face of `s` that faces the camera, if the mesh draws all of it.
    fn of(s: &Slab) -> Option<Self> {
        let (off, normal) = [(s.lo, -s.axis), (s.hi, s.axis)].into_iter().find(|(off, n)| MeshBuilder::facing(&(s.centre + s.axis * *off), n))?;
        let centre = s.centre + s.axis * off;
        let ring = Ring::new(&s.axis, SLAB_SIDES);
        let drawn = std::iter::once(centre).chain((0..SLAB_SIDES).map(|k| centre + ring.dir(k) * s.radius)).all(|p| p.z > NEAR);
        drawn.then(|| Occluder { centre, normal, inner_radius: s.radius * (std::f64::consts::PI / SLAB_SIDES as f64).cos() })
    }

    /// Whether the face hides every point of the convex hull of `points`:
    /// each lies beyond the face's plane, and its ray from the camera
    /// crosses that plane inside the polygon (both by MARGIN). The rays
    /// through a convex face form a convex cone and the points beyond its
    /// plane a half-space, so the hull's points are hidden too. With an
    /// ideal lens the rasterised face covers the pixel of each such ray and
    /// is nearer, so the depth test rejects whatever the hull would draw
    /// there: leaving it out changes no pixel.
    fn hides(&self, points: &[Vector3<f64>]) -> bool {
        let nc = self.normal.dot(&self.centre);
        points.iter().all(|x| {
            let nx = self.normal.dot(x);
            // nc < 0 (the camera is on the normal's side): nx < nc < 0;
            // a NaN is not behind.
            let behind = nx < nc - Self::MARGIN;
            if !behind {
                return false;
            }
            let q = x * (nc / nx);
            (q - self.centre).norm() < self.inner_radius - Self::MARGIN
        })
    }
}

struct MeshBuilder<'a> {
    camera: &'a Camera,
    /// Largest normalised radius a vertex may have with a distorted lens
    /// (beyond it the polynomial folds back into the image).
    max_r2: f64,
    out: Vec<MeshVertex>,
}

impl MeshBuilder<'_> {
    fn vertex(&self, x: &Vector3<f64>, normal: &Vector3<f64>, level: f64, shaded: bool) -> Option<MeshVertex> {
        if x.z <= NEAR {
            return None;
        }
        let n = nalgebra::Vector2::new(x.x / x.z, x.y / x.z);
        if n.norm_squared() > self.max_r2 {
            return None;
        }
        let p = self.camera.project(&Point3::from(*x))?;
        let c = self.camera;
        let ndc_x = (p.x + 0.5) * 2.0 / c.width as f64 - 1.0;
        let ndc_y = 1.0 - (p.y + 0.5) * 2.0 / c.height as f64;
        let z = x.z;
        let (a, b) = depth_coefficients();
        let lit = if shaded { level * (0.35 + 0.65 * normal.dot(&(-x.normalize())).abs()) } else { level };
        Some(MeshVertex { clip: [(ndc_x * z) as f32, (ndc_y * z) as f32, (a * z - b) as f32, z as f32], level: lit as f32 })
    }

    fn triangle(&mut self, p: [Vector3<f64>; 3], normals: [Vector3<f64>; 3], level: f64, shaded: bool) {
        let v: Option<Vec<MeshVertex>> = (0..3).map(|i| self.vertex(&p[i], &normals[i], level, shaded)).collect();
        if let Some(v) = v {
            self.out.extend(v);
        }
    }

    fn quad(&mut self, p: [Vector3<f64>; 4], n: [Vector3<f64>; 4], level: f64, shaded: bool) {
        self.triangle([p[0], p[1], p[2]], [n[0], n[1], n[2]], level, shaded);
        self.triangle([p[0], p[2], p[3]], [n[0], n[2], n[3]], level, shaded);
    }

    /// Whether a face with outward normal `n` through `p` faces the camera
    /// (at the origin): closed convex solids draw only those (back-face
    /// culling by geometry, so the winding of the triangles does not matter).
    fn facing(p: &Vector3<f64>, n: &Vector3<f64>) -> bool {
        n.dot(&-p) > 0.0
    }

    fn slab(&mut self, s: &Slab, level: f64) {
        let seg = SLAB_SIDES;
        let ring = Ring::new(&s.axis, seg);
        for (off, outward) in [(s.lo, -s.axis), (s.hi, s.axis)] {
            let c = s.centre + s.axis * off;
            if !Self::facing(&c, &outward) {
                continue;
            }
            for k in 0..seg {
                let (d0, d1) = (ring.dir(k), ring.dir(k + 1));
                self.triangle([c, c + d0 * s.radius, c + d1 * s.radius], [s.axis; 3], level, true);
            }
        }
        for k in 0..seg {
            let (d0, d1) = (ring.dir(k), ring.dir(k + 1));
            let (b0, t0) = (s.centre + s.axis * s.lo + d0 * s.radius, s.centre + s.axis * s.hi + d0 * s.radius);
            let (b1, t1) = (s.centre + s.axis * s.lo + d1 * s.radius, s.centre + s.axis * s.hi + d1 * s.radius);
            let mid = (b0 + t1) * 0.5;
            if Self::facing(&mid, &(d0 + d1)) {
                self.quad([b0, b1, t1, t0], [d0, d1, d1, d0], level, true);
            }
        }
    }

    fn cylinder(&mut self, a: &Vector3<f64>, b: &Vector3<f64>, radius: f64, level: f64) {
        let axis = b - a;
        if axis.norm() < 1e-9 {
            return;
        }
        let dir = axis.normalize();
        let sides = LEG_SIDES;
        let ring = Ring::new(&dir, sides);
        // Rings only where a distorted lens bends the leg's straight sides.
        let rings = if self.camera.has_distortion() { 8 } else { 1 };
        // End caps close the rod, so that culling the far faces is exact.
        for (c, outward) in [(*a, -dir), (*b, dir)] {
            if Self::facing(&c, &outward) {
                for k in 0..sides {
                    let (d0, d1) = (ring.dir(k), ring.dir(k + 1));
                    self.triangle([c, c + d0 * radius, c + d1 * radius], [outward; 3], level, true);
                }
            }
        }
        for k in 0..sides {
            let (d0, d1) = (ring.dir(k), ring.dir(k + 1));
            for j in 0..rings {
                let (s0, s1) = (j as f64 / rings as f64, (j + 1) as f64 / rings as f64);
                let (c0, c1) = (a + axis * s0, a + axis * s1);
                let mid = (c0 + c1) * 0.5 + (d0 + d1) * (0.5 * radius);
                if Self::facing(&mid, &(d0 + d1)) {
                    self.quad([c0 + d0 * radius, c0 + d1 * radius, c1 + d1 * radius, c1 + d0 * radius], [d0, d1, d1, d0], level, true);
                }
            }
        }
    }
}

/// Every triangle of the scene, projected: the plate and `solids` (the
/// robot's at `camera_from_pattern`, [`super::solids`]): the platform, the
/// rods, the base (the rods' 16-gons are inscribed in their cylinders, so
/// a dot the exact test calls visible is never touched).
///
/// With an ideal lens (`cull`), a rod or the base that the platform's
/// facing disc wholly hides is left out (see [`Occluder::hides`]): at the
/// servo goal and home poses the base and every leg: their fragments,
/// which the depth test would reject, and the legs' long thin triangles,
/// which cost the rasteriser per tile they cross.
pub(crate) fn scene_mesh(camera: &Camera, look: &PatternLook, robot: &RobotLook, solids: &Solids, camera_from_pattern: &Isometry3<f64>, cull: bool) -> Vec<MeshVertex> {
    let max_r2 = if camera.has_distortion() {
        let corners = [(-0.5, -0.5), (camera.width as f64 - 0.5, -0.5), (-0.5, camera.height as f64 - 0.5), (camera.width as f64 - 0.5, camera.height as f64 - 0.5)];
        let r2 = corners
            .iter()
            .map(|&(x, y)| camera.undistort(camera.pixel_to_normalized(&nalgebra::Point2::new(x, y))).norm_squared())
            .fold(0.0, f64::max);
        1.5 * r2
    } else {
        f64::INFINITY
    };
    let mut m = MeshBuilder { camera, max_r2, out: Vec::new() };
    // The plate, tessellated where a distorted lens bends its edges (an
    // ideal lens keeps them straight: two triangles).
    let [x0, y0, x1, y1] = robot.plate;
    let n = if camera.has_distortion() { 16 } else { 1 };
    let normal = camera_from_pattern.rotation * Vector3::z();
    let at = |i: usize, j: usize| {
        let p = Point3::new(x0 + (x1 - x0) * i as f64 / n as f64, y0 + (y1 - y0) * j as f64 / n as f64, 0.0);
        (camera_from_pattern * p).coords
    };
    for i in 0..n {
        for j in 0..n {
            m.quad([at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)], [normal; 4], look.plate_level, false);
        }
    }
    // Roughly front to back for the usual view (camera above the
    // platform), so that the depth test rejects early.
    let Solids { base, platform, rods } = solids;
    m.slab(platform, robot.platform_level);
    let occluder = if cull && !camera.has_distortion() { Occluder::of(platform) } else { None };
    let hidden = |points: &[Vector3<f64>]| occluder.as_ref().is_some_and(|o| o.hides(points));
    for r in rods {
        if (r.b - r.a).norm() >= 1e-9 && !hidden(&cylinder_vertices(&r.a, &r.b, r.radius)) {
            m.cylinder(&r.a, &r.b, r.radius, r.level);
        }
    }
    if !hidden(&slab_vertices(base)) {
        m.slab(base, robot.base_level);
    }
    m.out
}
