//! The figures `jointfree bench` and the criterion bench report: latency
//! of detection mode, tracking mode and the plain OpenCV baseline on the
//! same images in the same run, and their accuracy against the truth.

use std::time::Instant;

use jointfree_kinematics::se3::pose_distance;
use jointfree_scene::{Camera, GrayImage, Pattern};
use nalgebra::Isometry3;

use crate::{baseline::baseline_pose, locate_pattern, PoseSource, Tracker, VisionParams};

/// Latency (ms per frame, median over the frames) and pose error RMS (m, rad).
#[derive(Debug, Clone, PartialEq)]
pub struct VisionBench {
    pub frames: usize,
    pub detect_ms: f64,
    pub track_ms: f64,
    pub baseline_ms: f64,
    pub detect_translation_rms_m: f64,
    pub detect_rotation_rms_rad: f64,
    pub track_translation_rms_m: f64,
    pub track_rotation_rms_rad: f64,
    pub baseline_translation_rms_m: f64,
    pub baseline_rotation_rms_rad: f64,
    /// Frames each method posed.
    pub detect_posed: usize,
    pub track_posed: usize,
    pub baseline_posed: usize,
}

impl VisionBench {
    /// The figures as (key with unit, value), for `jointfree bench --json`.
    pub fn figures(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("vision_detect_ms", self.detect_ms),
            ("vision_track_ms", self.track_ms),
            ("baseline_vision_ms", self.baseline_ms),
            ("vision_detect_speedup_vs_baseline", self.detect_speedup()),
            ("vision_track_speedup_vs_baseline", self.track_speedup()),
            ("vision_translation_rms_m", self.detect_translation_rms_m),
            ("vision_rotation_rms_rad", self.detect_rotation_rms_rad),
            ("baseline_translation_rms_m", self.baseline_translation_rms_m),
            ("baseline_rotation_rms_rad", self.baseline_rotation_rms_rad),
            ("vision_frames", self.frames as f64),
        ]
    }

    /// baseline time / detection time (> 1: faster than the baseline).
    pub fn detect_speedup(&self) -> f64 {
        self.baseline_ms / self.detect_ms
    }
    pub fn track_speedup(&self) -> f64 {
        self.baseline_ms / self.track_ms
    }
    /// baseline error / our error, translation and rotation (> 1: more accurate).
    pub fn accuracy_gain(&self) -> (f64, f64) {
        (self.baseline_translation_rms_m / self.detect_translation_rms_m, self.baseline_rotation_rms_rad / self.detect_rotation_rms_rad)
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn rms(v: &[(f64, f64)]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    ((v.iter().map(|e| e.0 * e.0).sum::<f64>() / n).sqrt(), (v.iter().map(|e| e.1 * e.1).sum::<f64>() / n).sqrt())
}

/// Runs the three pipelines `repeats` times on each image (truth: the true
/// camera_from_pattern of each) and returns the figures. `images` are the
/// frames of a moving pattern, in order: tracking runs as the loop runs it,
/// frame k from the tracker's own pose of frame k − 1 (each repeat from a
/// fresh tracker, whose first frame is a detection and is not timed), never
/// from the answer.
pub fn bench_figures(images: &[GrayImage], truth: &[Isometry3<f64>], camera: &Camera, pattern: &Pattern, repeats: usize) -> VisionBench {
    let params = VisionParams::default();
    let repeats = repeats.max(1);
    let (mut td, mut tt, mut tb) = (Vec::new(), Vec::new(), Vec::new());
    let (mut ed, mut et, mut eb) = (Vec::new(), Vec::new(), Vec::new());
    for rep in 0..repeats {
        let mut tracker = Tracker::new(*camera, pattern.clone(), params.clone());
        for (img, t) in images.iter().zip(truth) {
            let s = Instant::now();
            let r = tracker.update(img);
            let dt = s.elapsed().as_secs_f64() * 1e3;
            if let Ok(e) = r {
                if e.mode == PoseSource::Tracking {
                    tt.push(dt);
                    if rep == 0 {
                        et.push(pose_distance(&e.camera_from_pattern, t));
                    }
                }
            }
        }
    }
    for (img, t) in images.iter().zip(truth) {
        let mut seed = None;
        for _ in 0..repeats {
            let s = Instant::now();
            let r = locate_pattern(img, camera, pattern, &params);
            td.push(s.elapsed().as_secs_f64() * 1e3);
            if let Ok(e) = r {
                seed = Some(e.camera_from_pattern);
            }
        }
        if let Some(p) = seed {
            ed.push(pose_distance(&p, t));
        }
        let mut bp = None;
        for _ in 0..repeats {
            let s = Instant::now();
            let r = baseline_pose(img, camera, pattern);
            tb.push(s.elapsed().as_secs_f64() * 1e3);
            if let Ok(b) = r {
                bp = Some(b.camera_from_pattern);
            }
        }
        if let Some(b) = bp {
            eb.push(pose_distance(&b, t));
        }
    }
    let (dtr, drr) = rms(&ed);
    let (ttr, trr) = rms(&et);
    let (btr, brr) = rms(&eb);
    VisionBench {
        frames: images.len(),
        detect_ms: median(td),
        track_ms: median(tt),
        baseline_ms: median(tb),
        detect_translation_rms_m: dtr,
        detect_rotation_rms_rad: drr,
        track_translation_rms_m: ttr,
        track_rotation_rms_rad: trr,
        baseline_translation_rms_m: btr,
        baseline_rotation_rms_rad: brr,
        detect_posed: ed.len(),
        track_posed: et.len(),
        baseline_posed: eb.len(),
    }
}
