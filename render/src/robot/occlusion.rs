//! The exact occlusion test of the dots: rays from the camera centre to
//! each dot's centre and rim, against the rods' cylinders (legs, arms,
//! forearms) and the base's and platform's slabs (the truth's visibility in
//! scene renders).

use jointfree_scene::Pattern;
use nalgebra::{Isometry3, Point3, Vector3};

use super::{solids, RobotLook, Slab, Solids};
use crate::RenderError;
use crate::truth::{rim_point, RIM_SAMPLES};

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

/// Which dots are hidden, wholly or in part, by a leg (arm, forearm), the
/// base or the platform (or seen from the unprinted side): rays from the
/// camera centre to the dot's centre and 64 rim points, tested against the
/// exact cylinders of the rods and slabs of the base and platform. An error
/// where the robot cannot take the pose (a Delta's arm that cannot reach).
pub fn occluded_dots(pattern: &Pattern, robot: &RobotLook, camera_from_pattern: &Isometry3<f64>) -> Result<Vec<bool>, RenderError> {
    Ok(occluded_by(pattern, &solids(robot, camera_from_pattern)?, camera_from_pattern))
}

/// [`occluded_dots`] against the solids of the pose, as the mesh draws them.
pub(crate) fn occluded_by(pattern: &Pattern, solids: &Solids, camera_from_pattern: &Isometry3<f64>) -> Vec<bool> {
    let face = pattern.viewed_from.seen_from(camera_from_pattern);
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
                solids.rods.iter().any(|r| segment_distance(&origin, &x, &r.a, &r.b) < r.radius)
                    || ray_hits_slab(&x, &solids.base)
                    || ray_hits_slab(&x, &solids.platform)
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mutation: `s0 = (c / a)` for `(−c / a)` in the t < 0 branch of
    /// `segment_distance` gives 2.022 for the parallel pair's 1.044: fails 1e-12.
    #[test]
    fn segment_distance_of_crossing_and_parallel_segments() {
        let z = Vector3::zeros();
        let d = segment_distance(&z, &Vector3::new(1.0, 0.0, 0.0), &Vector3::new(0.5, -1.0, 0.2), &Vector3::new(0.5, 1.0, 0.2));
        assert!((d - 0.2).abs() < 1e-12, "{d}");
        let d = segment_distance(&z, &Vector3::new(1.0, 0.0, 0.0), &Vector3::new(2.0, 0.3, 0.0), &Vector3::new(3.0, 0.3, 0.0));
        assert!((d - (1.0f64 + 0.09).sqrt()).abs() < 1e-12, "{d}");
    }

    /// Mutation: the ray's radial offset not projected off the slab's axis
    /// (`u = x` in `ray_hits_slab`) misses the disc on its axis: fails.
    #[test]
    fn slab_test_sees_through_the_hole_and_hits_the_disc() {
        let s = Slab { centre: Vector3::new(0.0, 0.0, 0.5), axis: Vector3::z(), radius: 0.1, lo: -0.01, hi: 0.01 };
        assert!(ray_hits_slab(&Vector3::new(0.0, 0.0, 1.0), &s));
        assert!(!ray_hits_slab(&Vector3::new(0.5, 0.0, 1.0), &s));
        // A target in front of the slab is not hidden by it.
        assert!(!ray_hits_slab(&Vector3::new(0.0, 0.0, 0.3), &s));
    }
}
