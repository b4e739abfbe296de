//! The rest of the robot for inspection images: how it looks
//! ([`RobotLook`]), its mechanism ([`Linkage`]: the hexapod or the Delta)
//! and its solids in the camera frame for a pose ([`solids`]: the base and
//! platform slabs, the rods), which [`mesh`] draws and [`occlusion`] tests
//! the dots against: both from one list, so that the drawing and the
//! truth's visibility cannot disagree.

mod mesh;
mod occlusion;

use jointfree_kinematics::{Delta, GoughStewart, KinematicsError, DELTA_LEGS};
use jointfree_scene::Pattern;
use nalgebra::{Isometry3, Point3, Vector3};

pub(crate) use mesh::{scene_mesh, MeshVertex};
pub use occlusion::occluded_dots;
pub(crate) use occlusion::occluded_by;

use crate::RenderError;

/// The mechanism between the base and the platform (or nacelle).
// One per look, built once: the Delta variant's size costs nothing, and
// boxing it would only add an allocation to every construction site.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Linkage {
    /// The Gough-Stewart platform: six straight legs A_i → B_i, from
    /// [`RobotLook::base_points_camera`] and
    /// [`RobotLook::platform_points_pattern`], of radius
    /// [`RobotLook::leg_radius`] and level [`RobotLook::leg_level`].
    Hexapod,
    /// Clavel's Delta: per leg the arm A_i → C_i(q_i) and the forearm
    /// parallelogram, two rods C_i ± h n_i → B_i ± h n_i (n_i = x_i × y_i,
    /// the actuator axis), with q_i the IKM at the pose.
    Delta(DeltaLinkage),
}

/// How a Delta is drawn. Its forearm rods take the look's `leg_radius` and
/// `leg_level`; its base slab runs through the A_i, its nacelle slab through
/// the B_i (behind the pattern plate, as the hexapod's platform).
#[derive(Debug, Clone, PartialEq)]
pub struct DeltaLinkage {
    /// The robot in the sensor frames (eq. 8), eye-to-hand: A_i, x_i, y_i in
    /// the camera frame, B_i in the pattern frame.
    pub model: Delta,
    /// h, half the width of each forearm parallelogram, metres.
    pub forearm_half_width: f64,
    /// Radius of the arms, metres.
    pub arm_radius: f64,
    pub arm_level: f64,
}

/// The rest of the robot (eye-to-hand: the base is fixed to the camera, the
/// platform carries the pattern). Grey levels are fractions of full scale.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotLook {
    /// The mechanism ([`Linkage::Hexapod`]: the legs of the two point
    /// lists below, kept on the look so that code placing a hexapod's
    /// joints by hand still does).
    pub linkage: Linkage,
    /// A_i in the camera frame (for a Delta: its three A_i, twice, as
    /// [`RobotLook::delta`] fills it; only the hexapod draws these).
    pub base_points_camera: [Point3<f64>; 6],
    /// B_i in the pattern frame (for a Delta: its three B_i, twice).
    pub platform_points_pattern: [Point3<f64>; 6],
    /// Radius of the legs (a Delta's forearm rods), metres.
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

/// The pattern's plate: `margin` wider than its dots.
fn plate_of(pattern: &Pattern, margin: f64) -> [f64; 4] {
    let mut plate = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for d in &pattern.dots {
        plate[0] = plate[0].min(d.x - d.r - margin);
        plate[1] = plate[1].min(d.y - d.r - margin);
        plate[2] = plate[2].max(d.x + d.r + margin);
        plate[3] = plate[3].max(d.y + d.r + margin);
    }
    plate
}

impl RobotLook {
    /// The robot of `model` (A_i in the camera frame, B_i in the pattern
    /// frame, as eye-to-hand) carrying `pattern`, with a plate 15 mm wider
    /// than the dots and default sizes and levels.
    pub fn new(model: &GoughStewart, pattern: &Pattern) -> Self {
        Self::with_points(Linkage::Hexapod, model.a.map(Point3::from), model.b.map(Point3::from), pattern)
    }

    fn with_points(linkage: Linkage, base_points_camera: [Point3<f64>; 6], platform_points_pattern: [Point3<f64>; 6], pattern: &Pattern) -> Self {
        Self {
            linkage,
            base_points_camera,
            platform_points_pattern,
            leg_radius: 0.008,
            base_margin: 0.03,
            base_thickness: 0.02,
            platform_margin: 0.02,
            platform_thickness: 0.012,
            plate: plate_of(pattern, 0.015),
            background_level: 0.05,
            base_level: 0.35,
            leg_level: 0.6,
            platform_level: 0.45,
        }
    }

    /// The Delta `model` (A_i, x_i, y_i in the camera frame, B_i in the
    /// pattern frame, eye-to-hand) carrying `pattern` on its nacelle, with
    /// the hexapod's plate, slabs and levels, forearm parallelograms 6 cm
    /// wide, arms 12 mm in radius at level 0.5 (between the nacelle's and
    /// the forearms', so that each part reads apart).
    pub fn delta(model: &Delta, pattern: &Pattern) -> Self {
        let linkage = Linkage::Delta(DeltaLinkage { model: model.clone(), forearm_half_width: 0.03, arm_radius: 0.012, arm_level: 0.5 });
        let a = std::array::from_fn(|i| Point3::from(model.a[i % DELTA_LEGS]));
        let b = std::array::from_fn(|i| Point3::from(model.b[i % DELTA_LEGS]));
        Self::with_points(linkage, a, b, pattern)
    }

    /// The scenario's true robot and pattern (eye-to-hand scenarios).
    pub fn from_scenario(s: &jointfree_scene::Scenario) -> Self {
        Self::new(&s.true_model(), &s.pattern())
    }

    /// The brightest of the levels (the mesh's shading only darkens them).
    pub(crate) fn peak_level(&self) -> f64 {
        let arm = match &self.linkage {
            Linkage::Hexapod => 0.0,
            Linkage::Delta(d) => d.arm_level,
        };
        [self.background_level, self.base_level, self.leg_level, self.platform_level, arm].into_iter().fold(0.0, f64::max)
    }

    pub(crate) fn validate(&self) -> Result<(), RenderError> {
        let pts = self.base_points_camera.iter().chain(self.platform_points_pattern.iter());
        if pts.flat_map(|p| p.coords.iter()).any(|v| !v.is_finite()) {
            return Err(RenderError::invalid("robot points", "must be finite"));
        }
        let mut sizes = vec![
            ("leg_radius", self.leg_radius),
            ("base_margin", self.base_margin),
            ("base_thickness", self.base_thickness),
            ("platform_margin", self.platform_margin),
            ("platform_thickness", self.platform_thickness),
        ];
        let mut levels = vec![
            ("background_level", self.background_level),
            ("base_level", self.base_level),
            ("leg_level", self.leg_level),
            ("platform_level", self.platform_level),
        ];
        if let Linkage::Delta(d) = &self.linkage {
            d.model.validate().map_err(|e| RenderError::invalid("linkage.model", e.to_string()))?;
            sizes.extend([("linkage.forearm_half_width", d.forearm_half_width), ("linkage.arm_radius", d.arm_radius)]);
            levels.push(("linkage.arm_level", d.arm_level));
        }
        for (key, v) in sizes {
            if !v.is_finite() || v < 0.0 {
                return Err(RenderError::invalid(key, format!("must be finite and >= 0, got {v}")));
            }
        }
        let p = self.plate;
        if !(p.iter().all(|v| v.is_finite()) && p[2] > p[0] && p[3] > p[1]) {
            return Err(RenderError::invalid("plate", format!("must be a non-empty rectangle, got {p:?}")));
        }
        for (key, v) in levels {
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

/// A straight rod (a leg, an arm, a forearm's bar) in the camera frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rod {
    pub(crate) a: Vector3<f64>,
    pub(crate) b: Vector3<f64>,
    pub(crate) radius: f64,
    pub(crate) level: f64,
}

/// Every solid of the robot at one pose, camera frame: what the mesh draws
/// and the occlusion test tests, in the mesh's drawing order.
#[derive(Debug, Clone)]
pub(crate) struct Solids {
    pub(crate) base: Slab,
    pub(crate) platform: Slab,
    pub(crate) rods: Vec<Rod>,
}

/// The robot's solids at `camera_from_pattern`: a Delta's arms take the
/// IKM's angles there, so a pose its arms cannot reach is an error naming
/// the arm (never a NaN in the mesh).
pub(crate) fn solids(robot: &RobotLook, camera_from_pattern: &Isometry3<f64>) -> Result<Solids, RenderError> {
    match &robot.linkage {
        Linkage::Hexapod => {
            let a: Vec<Vector3<f64>> = robot.base_points_camera.iter().map(|p| p.coords).collect();
            let b: Vec<Vector3<f64>> = robot.platform_points_pattern.iter().map(|p| p.coords).collect();
            let [base, platform] = slabs(robot, &a, &b, camera_from_pattern);
            let rods = (0..6)
                .map(|i| Rod { a: a[i], b: (camera_from_pattern * robot.platform_points_pattern[i]).coords, radius: robot.leg_radius, level: robot.leg_level })
                .collect();
            Ok(Solids { base, platform, rods })
        }
        Linkage::Delta(d) => {
            let m = &d.model;
            let q = m.joint_angles(camera_from_pattern).map_err(|e| match e {
                KinematicsError::Unreachable { leg, .. } => RenderError::Unreachable { arm: leg, reason: e.to_string() },
                other => RenderError::invalid("camera_from_pattern", other.to_string()),
            })?;
            let [base, platform] = slabs(robot, &m.a, &m.b, camera_from_pattern);
            let mut rods = Vec::with_capacity(3 * DELTA_LEGS);
            for (i, &qi) in q.iter().enumerate() {
                let c = m.elbow(i, qi);
                let b = (camera_from_pattern * Point3::from(m.b[i])).coords;
                let n = m.x[i].cross(&m.y[i]) * d.forearm_half_width;
                rods.push(Rod { a: m.a[i], b: c, radius: d.arm_radius, level: d.arm_level });
                for side in [n, -n] {
                    rods.push(Rod { a: c + side, b: b + side, radius: robot.leg_radius, level: robot.leg_level });
                }
            }
            Ok(Solids { base, platform, rods })
        }
    }
}

/// Base and platform slabs in the camera frame, through the base points
/// `a` (camera frame) and the platform points `b` (pattern frame).
fn slabs(robot: &RobotLook, a: &[Vector3<f64>], b: &[Vector3<f64>], camera_from_pattern: &Isometry3<f64>) -> [Slab; 2] {
    let ca = a.iter().sum::<Vector3<f64>>() / a.len() as f64;
    let cb = b.iter().sum::<Vector3<f64>>() / b.len() as f64;
    // The normal from three points a third of the circle apart (the
    // hexapod's 0, 2, 4; the Delta's 0, 1, 2).
    let (j, k) = (a.len() / 3, 2 * a.len() / 3);
    let mut na = (a[j] - a[0]).cross(&(a[k] - a[0]));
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

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::se3::pose_from_vectors;
    use jointfree_kinematics::DeltaDesign;

    /// The Delta's rods are its kinematics: each arm l_i long from A_i,
    /// each forearm rod L_i long, the pair parallel and 2h apart, ending
    /// at B_i ± h n_i; the hexapod's are its six legs.
    /// Mutation: the forearm rods ending at B_i without the offset h n_i
    /// (`solids`) makes leg 0's first rod 0.60075 m long for 0.6: fails.
    #[test]
    fn rods_follow_the_kinematics() {
        let design = DeltaDesign { base_radius: 0.2, nacelle_radius: 0.05, arm: 0.25, forearm: 0.6 };
        let fixed_from_base = pose_from_vectors(Vector3::new(0.05, -0.1, 1.4), Vector3::new(2.8, 0.3, -0.2));
        let mobile_from_nacelle = pose_from_vectors(Vector3::new(0.01, 0.02, -0.03), Vector3::new(0.1, -0.2, 0.4));
        let model = Delta::from_design(&design, &fixed_from_base, &mobile_from_nacelle).expect("valid");
        let pose = fixed_from_base * design.home(0.5).expect("home") * mobile_from_nacelle.inverse();
        let pattern = Pattern::grid(3, 0.02, 0.004, 0.006, jointfree_scene::Polarity::Dark);
        let robot = RobotLook::delta(&model, &pattern);
        let s = solids(&robot, &pose).expect("home is reachable");
        assert_eq!(s.rods.len(), 3 * DELTA_LEGS);
        let h = 0.03;
        for i in 0..DELTA_LEGS {
            let (arm, f0, f1) = (s.rods[3 * i], s.rods[3 * i + 1], s.rods[3 * i + 2]);
            assert!((arm.a - model.a[i]).norm() < 1e-12 && ((arm.b - arm.a).norm() - 0.25).abs() < 1e-12);
            let n = model.x[i].cross(&model.y[i]);
            let b = (pose * Point3::from(model.b[i])).coords;
            for (rod, side) in [(f0, 1.0), (f1, -1.0)] {
                assert!(((rod.b - rod.a).norm() - 0.6).abs() < 1e-9, "leg {i}: forearm {}", (rod.b - rod.a).norm());
                assert!((rod.a - (arm.b + n * side * h)).norm() < 1e-12, "leg {i}: the rod starts off the elbow");
                assert!((rod.b - (b + n * side * h)).norm() < 1e-12, "leg {i}: the rod ends {} m off B_i ± h n_i", (rod.b - (b + n * side * h)).norm());
            }
            assert!(((f0.b - f0.a) - (f1.b - f1.a)).norm() < 1e-12, "leg {i}: the parallelogram's rods are not parallel");
        }
        let hexapod = RobotLook::from_scenario(&jointfree_scene::Scenario::default_scenario());
        let s = solids(&hexapod, &pose).expect("a hexapod takes every pose");
        assert_eq!(s.rods.len(), 6);
        assert!(s.rods.iter().zip(&hexapod.base_points_camera).all(|(r, a)| r.a == a.coords && r.radius == hexapod.leg_radius));
    }
}
