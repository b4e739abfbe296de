//! The inspection picture: the dots found, their ids, the pattern
//! reprojected at the estimated pose and the pattern's axes.

use jointfree_scene::{Camera, GrayImage, Pattern};
use nalgebra::Point3;
use opencv::core::{Mat, Point, Scalar};
use opencv::prelude::*;

use crate::{project_disc, PoseEstimate, RefinedDot, VisionError};

/// An RGB picture, 8 bits per channel, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Overlay {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// The image as an 8-bit OpenCV matrix.
pub(crate) fn to_mat_u8(image: &GrayImage) -> Result<Mat, VisionError> {
    let bytes = image.to_u8();
    Ok(Mat::new_rows_cols_with_data(image.height as i32, image.width as i32, &bytes)?.try_clone()?)
}

fn pt(x: f64, y: f64) -> Point {
    // 4 bits of sub-pixel precision (OpenCV's `shift`).
    Point::new((x * 16.0).round() as i32, (y * 16.0).round() as i32)
}

/// Draws the overlay. Detected dots: green; identified ids: yellow; the
/// model's discs at the pose: magenta; axes x, y, z: red, green, blue.
pub fn draw_overlay(image: &GrayImage, camera: &Camera, pattern: &Pattern, detected: &[RefinedDot], estimate: Option<&PoseEstimate>) -> Result<Overlay, VisionError> {
    let grey = to_mat_u8(image)?;
    let mut bgr = Mat::default();
    opencv::imgproc::cvt_color(&grey, &mut bgr, opencv::imgproc::COLOR_GRAY2BGR, 0)?;
    let aa = opencv::imgproc::LINE_AA;
    let thick = ((image.width as f64 / 800.0).round() as i32).max(1);
    for d in detected {
        let r = (d.area / std::f64::consts::PI).sqrt();
        opencv::imgproc::circle(&mut bgr, pt(d.centroid.x, d.centroid.y), (r * 16.0) as i32, Scalar::new(0.0, 200.0, 0.0, 0.0), thick, aa, 4)?;
        let c = 3.0;
        opencv::imgproc::line(&mut bgr, pt(d.centroid.x - c, d.centroid.y), pt(d.centroid.x + c, d.centroid.y), Scalar::new(0.0, 255.0, 0.0, 0.0), 1, aa, 4)?;
        opencv::imgproc::line(&mut bgr, pt(d.centroid.x, d.centroid.y - c), pt(d.centroid.x, d.centroid.y + c), Scalar::new(0.0, 255.0, 0.0, 0.0), 1, aa, 4)?;
    }
    if let Some(est) = estimate {
        let pose = est.camera_from_pattern;
        for dot in &pattern.dots {
            // The disc's outline at the pose.
            let n = 48;
            let pts: Vec<Option<nalgebra::Point2<f64>>> = (0..=n)
                .map(|k| {
                    let a = k as f64 / n as f64 * std::f64::consts::TAU;
                    camera.project(&(pose * Point3::new(dot.x + dot.r * a.cos(), dot.y + dot.r * a.sin(), 0.0)))
                })
                .collect();
            for w in pts.windows(2) {
                if let (Some(a), Some(b)) = (w[0], w[1]) {
                    opencv::imgproc::line(&mut bgr, pt(a.x, a.y), pt(b.x, b.y), Scalar::new(255.0, 0.0, 255.0, 0.0), 1, aa, 4)?;
                }
            }
        }
        for d in &est.dots {
            if let Some(p) = project_disc(camera, &pose, &pattern.dots[d.id]) {
                let r = (p.area / std::f64::consts::PI).sqrt();
                let org = Point::new((d.centroid.x + 0.75 * r) as i32, (d.centroid.y - 0.75 * r) as i32);
                opencv::imgproc::put_text(&mut bgr, &d.id.to_string(), org, opencv::imgproc::FONT_HERSHEY_SIMPLEX, 0.5 * thick as f64, Scalar::new(0.0, 230.0, 255.0, 0.0), thick, aa, false)?;
            }
        }
        let extent = pattern.dots.iter().map(|d| d.x.abs().max(d.y.abs())).fold(0.0, f64::max).max(1e-3);
        let o = camera.project(&(pose * Point3::origin()));
        let axes = [(Point3::new(extent, 0.0, 0.0), Scalar::new(0.0, 0.0, 255.0, 0.0)), (Point3::new(0.0, extent, 0.0), Scalar::new(0.0, 255.0, 0.0, 0.0)), (Point3::new(0.0, 0.0, extent), Scalar::new(255.0, 0.0, 0.0, 0.0))];
        if let Some(o) = o {
            for (end, color) in axes {
                if let Some(e) = camera.project(&(pose * end)) {
                    opencv::imgproc::line(&mut bgr, pt(o.x, o.y), pt(e.x, e.y), color, 2 * thick, aa, 4)?;
                }
            }
        }
    }
    let bytes = bgr.data_bytes()?;
    let mut rgb = Vec::with_capacity(bytes.len());
    for px in bytes.chunks_exact(3) {
        rgb.extend_from_slice(&[px[2], px[1], px[0]]);
    }
    Ok(Overlay { width: image.width, height: image.height, rgb })
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_scene::Scenario;

    #[test]
    fn overlay_draws_the_dots_and_the_model() {
        let s = Scenario::default_scenario();
        let (cam, pat) = (s.camera_model(), s.pattern());
        let pose = s.camera_from_pattern(&s.home_pose());
        let (img, truth) = crate::synthetic::render(&cam, &pat, &pose, &crate::synthetic::SyntheticParams::default());
        let est = crate::locate_pattern(&img, &cam, &pat, &crate::VisionParams::default()).expect("pose");
        let ov = draw_overlay(&img, &cam, &pat, &[], Some(&est)).expect("overlay");
        assert_eq!(ov.rgb.len(), (cam.width * cam.height * 3) as usize);
        // The model's outline (magenta) passes through each dot's rim.
        // A corner dot, away from the drawn axes.
        let t = &truth[0];
        let r = (t.area_px / std::f64::consts::PI).sqrt();
        let (x, y) = ((t.center_px.x - r).round() as usize, t.center_px.y.round() as usize);
        let hit = (y - 2..y + 3).any(|yy| {
            (x - 2..x + 3).any(|xx| {
                let i = (yy * cam.width as usize + xx) * 3;
                let (r, g, b) = (ov.rgb[i] as i32, ov.rgb[i + 1] as i32, ov.rgb[i + 2] as i32);
                r > g + 60 && b > g + 60
            })
        });
        assert!(hit, "no outline drawn at ({x}, {y})");
    }
}
