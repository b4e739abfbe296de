//! The rest of the robot for inspection images: base, six legs, platform
//! and the pattern plate, as meshes projected on the CPU, and the exact
//! occlusion test of the dots behind them.

use jointfree_kinematics::GoughStewart;
use jointfree_scene::{Camera, Pattern};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::gpu::{FAR, NEAR};
use crate::truth::{printed_face_seen, rim_point, RIM_SAMPLES};
use crate::{PatternLook, RenderError};

/// The rest of the robot (eye-to-hand: the base is fixed to the camera, the
/// platform carries the pattern). Grey levels are fractions of full scale.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotLook {
    /// A_i in the camera frame.
    pub base_points_camera: [Point3<f64>; 6],
    /// B_i in the pattern frame.
    pub platform_points_pattern: [Point3<f64>; 6],
    /// Radius of the legs, metres.
    pub leg_radius: f64,
    /// The base plate: a disc through the A_i, this much wider than their
    /// circle, this thick (extending away from the platform).
    pub base_margin: f64,
    pub base_thickness: f64,
    /// The platform: a disc through the B_i, this much wider, this thick
    /// (centred on the B_i, kept behind the pattern plate).
    pub platform_margin: f64,
    pub platform_thickness: f64,
    /// The pattern plate, a rectangle in the pattern plane: x_min, y_min,
    /// x_max, y_max, metres.
    pub plate: [f64; 4],
    pub background_level: f64,
    pub base_level: f64,
    pub leg_level: f64,
    pub platform_level: f64,
}

impl RobotLook {
    /// The robot of `model` (A_i in the camera frame, B_i in the pattern
    /// frame, as eye-to-hand) carrying `pattern`, with a plate 15 mm wider
    /// than the dots and default sizes and levels.
    pub fn new(model: &GoughStewart, pattern: &Pattern) -> Self {
        let margin = 0.015;
        let mut plate = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for d in &pattern.dots {
            plate[0] = plate[0].min(d.x - d.r - margin);
            plate[1] = plate[1].min(d.y - d.r - margin);
            plate[2] = plate[2].max(d.x + d.r + margin);
            plate[3] = plate[3].max(d.y + d.r + margin);
        }
        Self {
            base_points_camera: model.a.map(Point3::from),
            platform_points_pattern: model.b.map(Point3::from),
            leg_radius: 0.008,
            base_margin: 0.03,
            base_thickness: 0.02,
            platform_margin: 0.02,
            platform_thickness: 0.012,
            plate,
            background_level: 0.05,
            base_level: 0.35,
            leg_level: 0.6,
            platform_level: 0.45,
        }
    }

    /// The scenario's true robot and pattern (eye-to-hand scenarios).
    pub fn from_scenario(s: &jointfree_scene::Scenario) -> Self {
        Self::new(&s.true_model(), &s.pattern())
    }

    /// The brightest of the levels (the mesh's shading only darkens them).
    pub(crate) fn peak_level(&self) -> f64 {
        [self.background_level, self.base_level, self.leg_level, self.platform_level].into_iter().fold(0.0, f64::max)
    }

    pub(crate) fn validate(&self) -> Result<(), RenderError> {
        let pts = self.base_points_camera.iter().chain(self.platform_points_pattern.iter());
        if pts.flat_map(|p| p.coords.iter()).any(|v| !v.is_finite()) {
            return Err(RenderError::invalid("robot points", "must be finite"));
        }
        for (key, v) in [
            ("leg_radius", self.leg_radius),
            ("base_margin", self.base_margin),
            ("base_thickness", self.base_thickness),
            ("platform_margin", self.platform_margin),
            ("platform_thickness", self.platform_thickness),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(RenderError::invalid(key, format!("must be finite and >= 0, got {v}")));
            }
        }
        let p = self.plate;
        if !(p.iter().all(|v| v.is_finite()) && p[2] > p[0] && p[3] > p[1]) {
            return Err(RenderError::invalid("plate", format!("must be a non-empty rectangle, got {p:?}")));
        }
        for (key, v) in [
            ("background_level", self.background_level),
            ("base_level", self.base_level),
            ("leg_level", self.leg_level),
            ("platform_level", self.platform_level),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(RenderError::invalid(key, format!("must be in [0, 1], got {v}")));
            }
        }
        Ok(())
    }
}

/// One mesh vertex as mesh.wgsl takes it: clip coordinates and grey level.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct MeshVertex {
    clip: [f32; 4],
    level: f32,
}

/// A thick disc (a short cylinder): centre, unit axis, radius, the offsets
/// of its two faces along the axis.
#[derive(Debug, Clone, Copy)]
struct Slab {
    centre: Vector3<f64>,
    axis: Vector3<f64>,
    radius: f64,
    lo: f64,
    hi: f64,
}

/// Base and platform slabs in the camera frame.
fn slabs(robot: &RobotLook, camera_from_pattern: &Isometry3<f64>) -> [Slab; 2] {
    let a: Vec<Vector3<f64>> = robot.base_points_camera.iter().map(|p| p.coords).collect();
    let b: Vec<Vector3<f64>> = robot.platform_points_pattern.iter().map(|p| p.coords).collect();
    let ca = a.iter().sum::<Vector3<f64>>() / 6.0;
    let cb = b.iter().sum::<Vector3<f64>>() / 6.0;
    let mut na = (a[2] - a[0]).cross(&(a[4] - a[0]));
    if na.norm() < 1e-12 {
        na = Vector3::z();
    }
    let mut na = na.normalize();
    // The base extends away from the platform.
    let cb_camera = (camera_from_pattern * Point3::from(cb)).coords;
    if na.dot(&(cb_camera - ca)) > 0.0 {
        na = -na;
    }
    let ra = a.iter().map(|p| (p - ca).norm()).fold(0.0, f64::max) + robot.base_margin;
    let base = Slab { centre: ca, axis: na, radius: ra, lo: 0.0, hi: robot.base_thickness };
    // Platform in the pattern frame, kept behind the plate (z = 0).
    let rb = b.iter().map(|p| (p - cb).norm()).fold(0.0, f64::max) + robot.platform_margin;
    let half = 0.5 * robot.platform_thickness;
    let (mut lo, mut hi) = (cb.z - half, cb.z + half);
    if cb.z < 0.0 {
        hi = hi.min(-0.001);
        lo = lo.min(hi - 1e-4);
    } else {
        lo = lo.max(0.001);
        hi = hi.max(lo + 1e-4);
    }
    let c_pat = Vector3::new(cb.x, cb.y, 0.0);
    let platform = Slab {
        centre: (camera_from_pattern * Point3::from(c_pat)).coords,
        axis: camera_from_pattern.rotation * Vector3::z(),
        radius: rb,
        lo,
        hi,
    };
    [base, platform]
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
        let a = FAR / (FAR - NEAR);
        let b = FAR * NEAR / (FAR - NEAR);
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

/// Every triangle of the scene, projected: the plate, the platform, the
/// base and the legs (the legs' 16-gons are inscribed in their cylinders,
/// so a dot the exact test calls visible is never touched).
///
/// With an ideal lens (`cull`), a leg or the base that the platform's
/// facing disc wholly hides is left out (see [`Occluder::hides`]): at the
/// servo goal and home poses the base and every leg: their fragments,
/// which the depth test would reject, and the legs' long thin triangles,
/// which cost the rasteriser per tile they cross.
pub(crate) fn scene_mesh(camera: &Camera, look: &PatternLook, robot: &RobotLook, camera_from_pattern: &Isometry3<f64>, cull: bool) -> Vec<MeshVertex> {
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
    let [base, platform] = slabs(robot, camera_from_pattern);
    m.slab(&platform, robot.platform_level);
    let occluder = if cull && !camera.has_distortion() { Occluder::of(&platform) } else { None };
    let hidden = |points: &[Vector3<f64>]| occluder.as_ref().is_some_and(|o| o.hides(points));
    for i in 0..6 {
        let a = robot.base_points_camera[i].coords;
        let b = (camera_from_pattern * robot.platform_points_pattern[i]).coords;
        if (b - a).norm() >= 1e-9 && !hidden(&cylinder_vertices(&a, &b, robot.leg_radius)) {
            m.cylinder(&a, &b, robot.leg_radius, robot.leg_level);
        }
    }
    if !hidden(&slab_vertices(&base)) {
        m.slab(&base, robot.base_level);
    }
    m.out
}

/// Shortest distance between segments p0-p1 and q0-q1.
fn segment_distance(p0: &Vector3<f64>, p1: &Vector3<f64>, q0: &Vector3<f64>, q1: &Vector3<f64>) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let (s, t);
    if a <= 1e-18 && e <= 1e-18 {
        return r.norm();
    }
    if a <= 1e-18 {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= 1e-18 {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > 1e-18 { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}

/// Whether the segment from the camera centre to `x` passes through the slab.
fn ray_hits_slab(x: &Vector3<f64>, s: &Slab) -> bool {
    // Intersect with the two faces and the side wall, sampled along the ray
    // where it is inside the slab's thickness.
    let along = |p: &Vector3<f64>| (p - s.centre).dot(&s.axis);
    let (h0, h1) = (along(&Vector3::zeros()), along(x));
    // Parameter range where the height lies within [lo, hi].
    let (mut t_lo, mut t_hi) = (0.0f64, 1.0f64);
    if (h1 - h0).abs() < 1e-15 {
        if h0 < s.lo || h0 > s.hi {
            return false;
        }
    } else {
        let ta = (s.lo - h0) / (h1 - h0);
        let tb = (s.hi - h0) / (h1 - h0);
        t_lo = t_lo.max(ta.min(tb));
        t_hi = t_hi.min(ta.max(tb));
    }
    // Stop short of the target point itself (it may sit on the slab's face).
    t_hi = t_hi.min(1.0 - 1e-9);
    if t_lo >= t_hi {
        return false;
    }
    // The radial offset along the ray is affine in t, t u − w, so its
    // squared length is a quadratic: minimise it in closed form.
    let u = x - s.axis * x.dot(&s.axis);
    let w = s.centre - s.axis * s.centre.dot(&s.axis);
    let uu = u.norm_squared();
    let t = if uu > 0.0 { (u.dot(&w) / uu).clamp(t_lo, t_hi) } else { t_lo };
    (u * t - w).norm() <= s.radius
}

/// Which dots are hidden, wholly or in part, by a leg, the base or the
/// platform (or seen from the unprinted side): rays from the camera centre
/// to the dot's centre and 64 rim points, tested against the exact
/// cylinders of the legs and slabs of the base and platform.
pub fn occluded_dots(pattern: &Pattern, robot: &RobotLook, camera_from_pattern: &Isometry3<f64>) -> Vec<bool> {
    let face = printed_face_seen(pattern, camera_from_pattern);
    let [base, platform] = slabs(robot, camera_from_pattern);
    let legs: Vec<(Vector3<f64>, Vector3<f64>)> = (0..6)
        .map(|i| (robot.base_points_camera[i].coords, (camera_from_pattern * robot.platform_points_pattern[i]).coords))
        .collect();
    let origin = Vector3::zeros();
    pattern
        .dots
        .iter()
        .map(|dot| {
            if !face {
                return true;
            }
            let centre = (camera_from_pattern * Point3::new(dot.x, dot.y, 0.0)).coords;
            let samples = std::iter::once(centre)
                .chain((0..RIM_SAMPLES).map(|k| rim_point(dot, camera_from_pattern, 2.0 * std::f64::consts::PI * k as f64 / RIM_SAMPLES as f64).coords));
            samples.into_iter().any(|x| {
                legs.iter().any(|(a, b)| segment_distance(&origin, &x, a, b) < robot.leg_radius) || ray_hits_slab(&x, &base) || ray_hits_slab(&x, &platform)
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_of_crossing_and_parallel_segments() {
        let z = Vector3::zeros();
        let d = segment_distance(&z, &Vector3::new(1.0, 0.0, 0.0), &Vector3::new(0.5, -1.0, 0.2), &Vector3::new(0.5, 1.0, 0.2));
        assert!((d - 0.2).abs() < 1e-12, "{d}");
        let d = segment_distance(&z, &Vector3::new(1.0, 0.0, 0.0), &Vector3::new(2.0, 0.3, 0.0), &Vector3::new(3.0, 0.3, 0.0));
        assert!((d - (1.0f64 + 0.09).sqrt()).abs() < 1e-12, "{d}");
    }

    #[test]
    fn slab_test_sees_through_the_hole_and_hits_the_disc() {
        let s = Slab { centre: Vector3::new(0.0, 0.0, 0.5), axis: Vector3::z(), radius: 0.1, lo: -0.01, hi: 0.01 };
        assert!(ray_hits_slab(&Vector3::new(0.0, 0.0, 1.0), &s));
        assert!(!ray_hits_slab(&Vector3::new(0.5, 0.0, 1.0), &s));
        // A target in front of the slab is not hidden by it.
        assert!(!ray_hits_slab(&Vector3::new(0.0, 0.0, 0.3), &s));
    }
}
