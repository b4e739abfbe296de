//! The plain OpenCV pipeline the benchmarks compare against: OpenCV's
//! SimpleBlobDetector (multi-threshold binary blobs, keypoint centres) and
//! solvePnP ITERATIVE on the raw keypoints, without perspective-bias
//! correction or noise weighting. SimpleBlobDetector gives no identities, so
//! the keypoints go through this crate's [`crate::identify`].

use jointfree_scene::{Camera, GrayImage, Pattern, Polarity};
use nalgebra::{Isometry3, Matrix2, Point2, Translation3, UnitQuaternion, Vector3};
use opencv::core::{KeyPoint, Mat, Point2d, Point3d, Vector};
use opencv::prelude::*;

use crate::overlay::to_mat_u8;
use crate::{identify, IdentifyParams, RefinedDot, VisionError};

/// The baseline's result.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselinePose {
    pub camera_from_pattern: Isometry3<f64>,
    pub dots_found: usize,
    pub dots_identified: usize,
}

/// SimpleBlobDetector keypoints as dots (centre, area from the keypoint size).
pub fn baseline_dots(image: &GrayImage, polarity: Polarity) -> Result<Vec<RefinedDot>, VisionError> {
    let mat = to_mat_u8(image)?;
    let mut p = opencv::features2d::SimpleBlobDetector_Params::default()?;
    p.filter_by_color = true;
    p.blob_color = if polarity == Polarity::Dark { 0 } else { 255 };
    p.filter_by_area = true;
    p.min_area = 20.0;
    p.max_area = 1.0e5;
    p.filter_by_circularity = false;
    p.filter_by_inertia = true;
    p.min_inertia_ratio = 0.05;
    p.filter_by_convexity = true;
    p.min_convexity = 0.9;
    let mut det = opencv::features2d::SimpleBlobDetector::create(p)?;
    let mut kps: Vector<KeyPoint> = Vector::new();
    det.detect(&mat, &mut kps, &opencv::core::no_array())?;
    Ok(kps
        .iter()
        .map(|k| {
            let r = k.size() as f64 / 2.0;
            let pt = k.pt();
            RefinedDot {
                centroid: Point2::new(pt.x as f64, pt.y as f64),
                covariance: Matrix2::identity() * 0.01,
                moments: Matrix2::identity() * (r * r / 4.0),
                area: std::f64::consts::PI * r * r,
                contrast: 0.0,
                background: 0.0,
                noise_sigma: 0.0,
                ring_residual: 0.0,
                edge_extra_px: 0.0,
                noise_correlation_area: 1.0,
                psf: None,
                plate: None,
                iterations: 0,
            }
        })
        .collect())
}

/// The plain pipeline on one image.
pub fn baseline_pose(image: &GrayImage, camera: &Camera, pattern: &Pattern) -> Result<BaselinePose, VisionError> {
    let dots = baseline_dots(image, pattern.polarity)?;
    // The plain pipeline checks no shapes and no absolute size.
    let params = IdentifyParams { size_tolerance: 0.45, shape_tolerance: f64::INFINITY, whole_shape_tolerance: f64::INFINITY, scale_tolerance: f64::INFINITY, ..Default::default() };
    let id = identify(&dots, camera, pattern, None, &params)?;
    let obj: Vector<Point3d> = id.dots.iter().map(|d| Point3d::new(pattern.dots[d.id].x, pattern.dots[d.id].y, 0.0)).collect();
    let img: Vector<Point2d> = id.dots.iter().map(|d| Point2d::new(d.centroid.x, d.centroid.y)).collect();
    let k = Mat::from_slice_2d(&[[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])?;
    let dist = Mat::from_slice(&camera.distortion)?.try_clone()?;
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    // ITERATIVE starts from a homography for planar targets; it can land on
    // the mirrored planar solution, which a plain pipeline does not check.
    opencv::calib3d::solve_pnp(&obj, &img, &k, &dist, &mut rvec, &mut tvec, false, opencv::calib3d::SOLVEPNP_ITERATIVE)?;
    let r = Vector3::new(*rvec.at::<f64>(0)?, *rvec.at::<f64>(1)?, *rvec.at::<f64>(2)?);
    let t = Vector3::new(*tvec.at::<f64>(0)?, *tvec.at::<f64>(1)?, *tvec.at::<f64>(2)?);
    Ok(BaselinePose {
        camera_from_pattern: Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r)),
        dots_found: dots.len(),
        dots_identified: id.dots.len(),
    })
}
