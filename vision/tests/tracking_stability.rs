//! Tracking a still pattern for many noisy frames stays as accurate as
//! detection on each frame: the tracker must not drift or lock onto a wrong
//! pose (it once did after ~30 frames, when it extrapolated a velocity from
//! noise).

use jointfree_kinematics::se3::pose_distance;
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::Scenario;
use jointfree_vision::{locate_pattern, PoseSource, Tracker, VisionParams};

/// Mutation: the tracked dots taken at their predicted positions instead
/// of their measured centroids (tracker.rs `track`: the tracker keeps its
/// first pose) passes the accuracy bounds (1.85 µm RMS, detection 4.19) and
/// fails the same-frame agreement, 4.12 µm apart (bound 0.25 x 4.19 µm),
/// which was added for it.
#[test]
fn a_still_pattern_tracked_for_120_frames_stays_on_the_truth() {
    let s = Scenario::default_scenario();
    let camera = s.camera_model();
    let mut renderer = Renderer::new(&camera).expect("a wgpu adapter (lavapipe in CI)");
    let look = PatternLook::from_scenario(&s);
    let (goal, _) = s.servo_poses();
    let truth = s.camera_from_pattern(&goal);
    let params = VisionParams::default();
    let mut tracker = Tracker::new(camera, s.pattern(), params.clone());
    let (mut sq_track, mut sq_detect, mut sq_apart, mut tracked) = (0.0, 0.0, 0.0, 0usize);
    let frames = 120u64;
    for k in 0..frames {
        let f = renderer.render_pattern(&look, &truth, &s.image, k).expect("render");
        let det = locate_pattern(&f.image, &camera, &s.pattern(), &params).expect("detection poses every frame");
        let est = tracker.update(&f.image).expect("tracking poses every frame");
        let (dt, dr) = pose_distance(&est.camera_from_pattern, &truth);
        assert!(dt < 30e-6 && dr < 1e-3, "frame {k}: tracked pose {:.1} µm, {:.3} mrad from the truth", dt * 1e6, dr * 1e3);
        sq_track += dt * dt;
        sq_detect += pose_distance(&det.camera_from_pattern, &truth).0.powi(2);
        sq_apart += pose_distance(&est.camera_from_pattern, &det.camera_from_pattern).0.powi(2);
        tracked += usize::from(est.mode == PoseSource::Tracking);
    }
    let (rt, rd) = ((sq_track / frames as f64).sqrt(), (sq_detect / frames as f64).sqrt());
    let apart = (sq_apart / frames as f64).sqrt();
    eprintln!("tracking {:.2} µm RMS, detection {:.2} µm RMS, tracking vs detection of the same frame {:.2} µm RMS, {tracked} of {frames} frames tracked", rt * 1e6, rd * 1e6, apart * 1e6);
    assert!(tracked as u64 >= frames - 2, "only {tracked} frames tracked");
    assert!(rt < 1.3 * rd, "tracking RMS {:.2} µm vs detection {:.2} µm", rt * 1e6, rd * 1e6);
    // And it measures each frame: tracking and detection see the same
    // image noise, so they agree closer than either is to the truth
    // (measured 0.25 µm, 0.06 of detection's RMS, on the sharp images this
    // bound was set on; on the realistic default, where tracking carries
    // the previous frame's PSF and brightness field and detection fits its
    // own, 1.68 µm, 0.23, and 1.71 µm before the speed-up of stop 27: the
    // margin is thin there). A tracker that kept its first pose passes the
    // two bounds above (1.20 µm RMS) at 7.38 µm here (1.02 of detection's).
    assert!(apart < 0.25 * rd, "tracking and detection of the same frames {:.2} µm apart (RMS), detection {:.2} µm from the truth", apart * 1e6, rd * 1e6);
}
