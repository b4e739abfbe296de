//! The dots' instance data, on the CPU: each visible dot's footprint and the
//! homography from its pixels to its unit disc (pattern.wgsl draws one quad
//! per dot from it), and the frame's uniform.

use jointfree_scene::Camera;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Vector2};

use crate::clip::depth_coefficients;
use crate::renderer::packed_width;
use crate::truth::{rim_point, RIM_SAMPLES};
use crate::PatternLook;

/// How far in front of the plate's depth a dot is drawn (NDC depth units:
/// about 0.6 mm at 1 m), so it beats the plate but not a leg.
const DOT_DEPTH_BIAS: f32 = 3e-5;

/// Per-dot instance data, as `DotGpu` in pattern.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct DotGpu {
    h: [[f32; 4]; 3],
    pub(crate) bbox: [f32; 4],
    refs: [f32; 4],
    nref: [f32; 4],
}

/// pattern.wgsl's per-frame uniform: the camera, the clip depth, the plate.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct FrameGpu {
    ndc_scale: [f32; 2],
    inv_f: [f32; 2],
    dist: [f32; 4],
    dist2: [f32; 4],
    misc: [f32; 4],
}

impl FrameGpu {
    pub(crate) fn new(c: &Camera, look: &PatternLook) -> Self {
        let (a, b) = depth_coefficients();
        let [k1, k2, p1, p2, k3] = c.distortion;
        FrameGpu {
            ndc_scale: [2.0 / c.width as f32, 2.0 / c.height as f32],
            inv_f: [(1.0 / c.fx) as f32, (1.0 / c.fy) as f32],
            dist: [k1 as f32, k2 as f32, p1 as f32, p2 as f32],
            dist2: [k3 as f32, a as f32, b as f32, DOT_DEPTH_BIAS],
            misc: [look.plate_level as f32, 2.0 / packed_width(c.width) as f32, 0.0, 0.0],
        }
    }
}

/// Instance data of every dot the camera can see: its footprint and the
/// homography from the pixel (or ideal normalised) offset to its unit disc.
pub(crate) fn dot_instances(c: &Camera, look: &PatternLook, camera_from_pattern: &Isometry3<f64>) -> Vec<DotGpu> {
    if !look.pattern.viewed_from.seen_from(camera_from_pattern) {
        return Vec::new();
    }
    let r = camera_from_pattern.rotation.to_rotation_matrix();
    let rm = r.matrix();
    let t = camera_from_pattern.translation.vector;
    let normal = rm.column(2).into_owned();
    let plane_c = normal.dot(&t);
    if plane_c.abs() < 1e-12 {
        return Vec::new(); // the camera lies in the pattern plane
    }
    // G: (n, 1) -> homogeneous pattern-plane (x, y, 1); see pattern.wgsl.
    let rt = rm.transpose();
    let m = rt - (rt * t) * normal.transpose() / plane_c;
    let g = Matrix3::from_rows(&[m.row(0).into_owned(), m.row(1).into_owned(), (normal / plane_c).transpose()]);
    let delta = (look.dot_level - look.plate_level) as f32;
    let distorted = c.has_distortion();
    let (w, h) = (c.width as f64, c.height as f64);
    let mut out = Vec::with_capacity(look.pattern.dots.len());
    for dot in &look.pattern.dots {
        // Footprint: the projected rim, padded for the curvature between
        // samples and the half pixel each side.
        let mut lo = Vector2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        let mut behind = false;
        for k in 0..RIM_SAMPLES {
            let theta = 2.0 * std::f64::consts::PI * k as f64 / RIM_SAMPLES as f64;
            match c.project(&rim_point(dot, camera_from_pattern, theta)) {
                Some(p) => {
                    lo = lo.inf(&p.coords);
                    hi = hi.sup(&p.coords);
                }
                None => behind = true,
            }
        }
        if behind {
            continue; // a disc crossing the focal plane is not an image
        }
        let pad = 1.5 + 0.01 * (hi - lo).max();
        let x0 = ((lo.x - pad).floor() - 0.5).max(-0.5);
        let y0 = ((lo.y - pad).floor() - 0.5).max(-0.5);
        let x1 = ((hi.x + pad).ceil() + 0.5).min(w - 0.5);
        let y1 = ((hi.y + pad).ceil() + 0.5).min(h - 0.5);
        if x1 <= x0 || y1 <= y0 {
            continue;
        }
        let centre = c.project(&(camera_from_pattern * Point3::new(dot.x, dot.y, 0.0))).unwrap_or(Point2::new(lo.x, lo.y));
        let ref_px = Point2::new(centre.x.round().clamp(0.0, w - 1.0), centre.y.round().clamp(0.0, h - 1.0));
        let ref_d = c.pixel_to_normalized(&ref_px);
        let ref_n = if distorted { c.undistort(ref_d) } else { ref_d };
        let local = Matrix3::new(1.0 / dot.r, 0.0, -dot.x / dot.r, 0.0, 1.0 / dot.r, -dot.y / dot.r, 0.0, 0.0, 1.0);
        let shift = if distorted {
            Matrix3::new(1.0, 0.0, ref_n.x, 0.0, 1.0, ref_n.y, 0.0, 0.0, 1.0)
        } else {
            Matrix3::new(1.0 / c.fx, 0.0, ref_n.x, 0.0, 1.0 / c.fy, ref_n.y, 0.0, 0.0, 1.0)
        };
        let hm = local * g * shift;
        let row = |i: usize| [hm[(i, 0)] as f32, hm[(i, 1)] as f32, hm[(i, 2)] as f32, 0.0];
        out.push(DotGpu {
            h: [row(0), row(1), row(2)],
            bbox: [x0 as f32, y0 as f32, x1 as f32, y1 as f32],
            refs: [ref_px.x as f32, ref_px.y as f32, ref_d.x as f32, ref_d.y as f32],
            nref: [ref_n.x as f32, ref_n.y as f32, delta, 0.0],
        });
    }
    out
}

/// Whether two dots' quads share a packed fragment (the fast path writes
/// each group of 4 pixels from one dot only).
pub(crate) fn footprints_overlap(instances: &[DotGpu]) -> bool {
    let packed = |b: [f32; 4]| [((b[0] + 0.5) / 4.0).floor(), b[1], ((b[2] + 0.5) / 4.0).ceil(), b[3]];
    for (i, a) in instances.iter().enumerate() {
        for b in &instances[i + 1..] {
            let (a, b) = (packed(a.bbox), packed(b.bbox));
            if a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3] {
                return true;
            }
        }
    }
    false
}
