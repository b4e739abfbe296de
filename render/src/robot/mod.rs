//! The rest of the robot for inspection images: how it looks
//! ([`RobotLook`]) and its solids in the camera frame (the base and platform
//! slabs, the legs' segments), which [`mesh`] draws and [`occlusion`] tests
//! the dots against.

mod mesh;
mod occlusion;

use jointfree_kinematics::GoughStewart;
use jointfree_scene::Pattern;
use nalgebra::{Isometry3, Point3, Vector3};

pub(crate) use mesh::{scene_mesh, MeshVertex};
pub use occlusion::occluded_dots;

use crate::RenderError;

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

/// A thick disc (a short cylinder): centre, unit axis, radius, the offsets
/// of its two faces along the axis.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Slab {
    pub(crate) centre: Vector3<f64>,
    pub(crate) axis: Vector3<f64>,
    pub(crate) radius: f64,
    pub(crate) lo: f64,
    pub(crate) hi: f64,
}

/// Base and platform slabs in the camera frame.
pub(crate) fn slabs(robot: &RobotLook, camera_from_pattern: &Isometry3<f64>) -> [Slab; 2] {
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
