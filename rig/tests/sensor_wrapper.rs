//! `VisionSensor`, the loop's `PoseSensor`, against the vision calls it
//! wraps: on the same rendered frames of a moving pattern, detection mode
//! gives `locate_pattern`'s pose, covariance and dots exactly, tracking mode
//! a `Tracker`'s fed the same frames, and its own refusals say why.
//! Needs a GPU adapter (lavapipe here) and fails without one.

use jointfree_render::{PatternLook, Renderer};
use jointfree_rig::{CameraFrame, PatternSearch, PoseSensor, VisionSensor};
use jointfree_scene::Scenario;
use jointfree_vision::{locate_pattern, Tracker, VisionParams};
use nalgebra::{Translation3, UnitQuaternion, Vector3};

#[test]
fn the_vision_sensor_gives_exactly_what_vision_gives() {
    let s = Scenario::default_scenario();
    let (cam, pat) = (s.camera_model(), s.pattern());
    let mut r = Renderer::new(&cam).unwrap_or_else(|e| panic!("no GPU adapter for the sensor test (lavapipe is expected here): {e}"));
    let look = PatternLook::from_scenario(&s);
    let home = s.camera_from_pattern(&s.home_pose());
    // Half a millimetre and a few milliradians a frame, as in the loop.
    let frames: Vec<_> = (0..8)
        .map(|k| {
            let a = k as f64;
            let pose = Translation3::new(0.0005 * a, -0.0003 * a, 0.0004 * a) * home * UnitQuaternion::from_scaled_axis(Vector3::new(0.002, -0.003, 0.004) * a);
            r.render_pattern(&look, &pose, &s.image, 40 + k).expect("renders").image
        })
        .collect();
    for mode in [PatternSearch::Detect, PatternSearch::Track] {
        let mut sensor = VisionSensor::new(&s);
        sensor.mode = mode;
        let mut tracker = Tracker::new(cam, pat.clone(), VisionParams::default());
        for (k, img) in frames.iter().enumerate() {
            let m = sensor.measure(&CameraFrame::<6> { index: k as u64, timestamp: k as f64 / 60.0, image: Some(img.clone()), truth: None });
            let want = match mode {
                PatternSearch::Detect => locate_pattern(img, &cam, &pat, &VisionParams::default()),
                PatternSearch::Track => tracker.update(img),
            }
            .unwrap_or_else(|e| panic!("{mode:?} frame {k}: {e}"));
            assert!(m.failure.is_none(), "{mode:?} frame {k}: {:?}", m.failure);
            assert_eq!(m.camera_from_pattern, Some(want.camera_from_pattern), "{mode:?} frame {k}");
            assert_eq!(m.covariance, Some(want.covariance), "{mode:?} frame {k}");
            assert_eq!(m.reprojection_rms_px, Some(want.reprojection_rms_px), "{mode:?} frame {k}");
            let dots: Vec<(usize, [f64; 2])> = want.dots.iter().map(|d| (d.id, [d.centroid.x, d.centroid.y])).collect();
            assert_eq!(m.dots, dots, "{mode:?} frame {k}");
        }
        assert_eq!(sensor.redetections, 0, "{mode:?}: clean frames never trip the tracking gate");
    }
    // What vision cannot measure, the sensor refuses and says why.
    let mut sensor = VisionSensor::new(&s);
    let m = sensor.measure(&CameraFrame::<6> { index: 0, timestamp: 0.0, image: None, truth: None });
    assert!(m.camera_from_pattern.is_none() && m.failure.as_deref().is_some_and(|f| f.contains("no image")), "{m:?}");
    // A fit worse than the reprojection gate is rejected, with its RMS.
    sensor.max_reprojection_px = 1e-6;
    let m = sensor.measure(&CameraFrame::<6> { index: 1, timestamp: 0.0, image: Some(frames[0].clone()), truth: None });
    assert!(m.camera_from_pattern.is_none() && m.failure.as_deref().is_some_and(|f| f.contains("pose rejected")) && m.reprojection_rms_px.is_some(), "{m:?}");
}
