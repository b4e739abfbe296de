//! Camera sources for recorded images: the loop from an MJPG AVI that
//! OpenCV itself wrote (rendered frames, lavapipe here) against the same
//! frames as PNGs. No adapter: this test fails, loudly.

use jointfree_control::{Controller, ControllerConfig, Gain};
use jointfree_kinematics::se3::{exp_twist, log_pose};
use jointfree_kinematics::LEGS;
use jointfree_render::{PatternLook, Renderer};
use jointfree_rig::{run_servo, CameraSource, FolderSource, Goal, LegActuators, LoopConfig, Outcome, PatternSearch, Rig, RigError, ServoRun, VideoSource, VisionSensor};
use jointfree_scene::{GrayImage, Scenario};
use opencv::prelude::*;

/// Takes the commands and goes nowhere: recorded frames cannot be moved.
#[derive(Debug, Default)]
struct Recorder(Vec<[f64; LEGS]>);

impl LegActuators for Recorder {
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<(), RigError> {
        self.0.push(*q_dot);
        Ok(())
    }
}

/// The loop from a recording; the commands it sent come back beside the run.
fn servo_from(s: &Scenario, camera: impl CameraSource) -> (ServoRun, Recorder) {
    let (goal, _) = s.servo_poses();
    let config = ControllerConfig { gain: Gain::Constant(3.0), max_leg_speed: s.servo.max_leg_speed, ..ControllerConfig::default() };
    let mut ctl = Controller::new(s.nominal_model(), goal, config).expect("controller");
    let mut sensor = VisionSensor::new(s);
    sensor.mode = PatternSearch::Detect;
    let lc = LoopConfig { configuration: s.camera.configuration, period: 0.01, timeout: 100.0, stop_when_converged: false, rest_frames: 1, stall_seconds: None };
    let mut rig = Rig { camera, actuators: Recorder::default() };
    let run = run_servo(&mut rig, &mut sensor, &mut ctl, &Goal { fixed_from_goal: goal, true_fixed_from_goal: None }, &lc, |_, _| {});
    (run, rig.actuators)
}

/// What one noise draw of the recording gives.
struct Draw {
    jpeg_rms: f64,
    /// Pose error RMS against the truth, translation m: from the PNGs, from the video.
    png_error: f64,
    video_error: f64,
    /// Largest relative difference between the commands from the two.
    command_difference: f64,
}

/// Renders `n` frames along a path from the servo start towards the goal
/// (noise draw `seed`), writes them as PNGs and as an MJPG AVI through
/// OpenCV's default writer, runs the loop from each and compares.
fn record_and_servo(s: &Scenario, renderer: &mut Renderer, seed: u64, n: usize) -> Draw {
    let (goal, start) = s.servo_poses();
    let look = PatternLook::from_scenario(s);
    let tmp = tempfile::tempdir().expect("temp dir");
    let pngs = tmp.path().join("png");
    std::fs::create_dir_all(&pngs).expect("folder");
    let avi = tmp.path().join("run.avi");
    let avi = avi.to_str().expect("path");
    let (w, h) = (s.camera.width, s.camera.height);
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').expect("fourcc");
    let mut writer = opencv::videoio::VideoWriter::new(avi, fourcc, 100.0, opencv::core::Size::new(w as i32, h as i32), false).expect("writer");
    assert!(writer.is_opened().expect("opened"), "OpenCV cannot write MJPG here");
    let step = log_pose(&(start.inverse() * goal)) / 40.0;
    let mut originals: Vec<GrayImage> = Vec::new();
    let mut truth = Vec::new();
    for k in 0..n {
        let fixed_from_mobile = start * exp_twist(&(step * k as f64));
        truth.push(fixed_from_mobile);
        let frame = renderer.render_pattern(&look, &s.camera_from_pattern(&fixed_from_mobile), &s.image, seed * 1000 + k as u64).expect("render");
        frame.image.save_png(&pngs.join(format!("frame_{k:03}.png"))).expect("png");
        let bytes = frame.image.to_u8();
        let mat = opencv::core::Mat::new_rows_cols_with_data(h as i32, w as i32, &bytes).expect("mat");
        writer.write(&mat).expect("write frame");
        originals.push(frame.image);
    }
    writer.release().expect("close the video");

    // What the compression did to the pixels, measured on the decoded frames.
    let mut video = VideoSource::open(avi, w, h, 0.01).expect("open the video");
    let (mut sq, mut count) = (0.0, 0usize);
    for img in &originals {
        let v = video.capture().expect("frame").image.expect("image");
        sq += v.data.iter().zip(&img.data).map(|(a, b)| (*a as f64 - *b as f64).powi(2)).sum::<f64>();
        count += img.data.len();
    }
    let end = video.capture().expect_err("the file has n frames");
    assert!(matches!(end, RigError::EndOfStream { frames, .. } if frames == n as u64), "{end}");
    assert!(end.to_string().ends_with(&format!("run.avi: end of stream after {n} frames")), "{end}");

    let (a, from_png) = servo_from(s, FolderSource::open(&pngs, w, h, 0.01).expect("folder"));
    let (b, from_avi) = servo_from(s, VideoSource::open(avi, w, h, 0.01).expect("video"));
    for r in [&a, &b] {
        let Outcome::Error(e) = &r.outcome else { panic!("a recording ends at its end: {:?}", r.outcome) };
        assert!(e.contains(&format!("end of stream after {n} frames")), "{e}");
        assert_eq!(r.records.len(), n, "every frame seen");
        assert!(r.records.iter().all(|x| x.measured.is_some()), "every frame posed");
    }
    let err = |r: &ServoRun| {
        let sq: f64 = r.records.iter().zip(&truth).map(|(x, t)| jointfree_kinematics::se3::pose_distance(&x.measured.expect("pose"), t).0.powi(2)).sum();
        (sq / n as f64).sqrt()
    };
    let command_difference = from_png.0.iter().zip(&from_avi.0).map(|(p, v)| {
        let d: f64 = p.iter().zip(v).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
        d / p.iter().map(|a| a * a).sum::<f64>().sqrt().max(1e-12)
    });
    Draw { jpeg_rms: (sq / count as f64).sqrt(), png_error: err(&a), video_error: err(&b), command_difference: command_difference.fold(0.0, f64::max) }
}

/// OpenCV's default MJPG writer (FFmpeg's encoder at its default quality)
/// leaves a JPEG error about as large as the scenario's sensor noise,
/// concentrated on the dots' edges, so it costs more pose accuracy than
/// white noise of the same RMS would (about √2). On the default scenario's
/// realistic camera, over 3 noise draws of 30 frames, the JPEG error is
/// 2.46 grey levels RMS and the video's pose error against the truth
/// 1.66-1.80x the PNGs' (8.0-8.8 µm → 14.4-15.0 µm; on the sharp images
/// before #14, 2.11-2.32x over 4 draws). The bound, 2.1x, is the largest
/// draw plus twice the spread of the ratios; the commands from the two
/// differ by under 1 % (0.30-0.48 % measured). Mutation: scaling the
/// video's pixels by 0.95 on read (a wrong 8-bit conversion) fails the
/// pixel-error bound.
#[test]
fn the_loop_runs_from_an_opencv_mjpg_video_as_from_its_pngs_within_the_jpeg_error() {
    let s = Scenario::default_scenario();
    let mut renderer = Renderer::new(&s.camera_model()).expect("a wgpu adapter (lavapipe)");
    let sigma = (s.image.read_noise.powi(2) + 1.0 / 12.0).sqrt();
    let draws: Vec<Draw> = (1..=3).map(|seed| record_and_servo(&s, &mut renderer, seed, 30)).collect();
    for d in &draws {
        println!(
            "JPEG pixel error RMS {:.3} levels (read noise {sigma:.3}); pose error RMS: PNG {:.3} µm, video {:.3} µm ({:.2}x); commands differ by {:.3} % at most",
            d.jpeg_rms,
            d.png_error * 1e6,
            d.video_error * 1e6,
            d.video_error / d.png_error,
            d.command_difference * 100.0
        );
        assert!(d.jpeg_rms > 0.0 && d.jpeg_rms < 1.5 * sigma, "JPEG pixel error {} levels", d.jpeg_rms);
        assert!(d.video_error <= 2.1 * d.png_error, "the video's poses are {:.2}x worse than the PNGs'", d.video_error / d.png_error);
        assert!(d.png_error < 20e-6, "PNG pose error {} m", d.png_error);
        assert!(d.command_difference < 0.01, "commands differ by {:.3} %", d.command_difference * 100.0);
    }
}

/// Mutation: `FolderSource` numbering its frames from 1 (the index taken
/// after `self.next += 1`) names b.png frame 2: fails.
#[test]
fn camera_sources_name_the_source_and_what_is_wrong() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let e = VideoSource::open(dir.join("nope.avi").to_str().expect("path"), 64, 48, 0.01).expect_err("missing");
    assert!(e.to_string().contains("nope.avi: cannot open the camera source: no such video file"), "{e}");
    std::fs::write(dir.join("junk.avi"), b"not a video").expect("write");
    let e = VideoSource::open(dir.join("junk.avi").to_str().expect("path"), 64, 48, 0.01).expect_err("junk");
    assert!(e.to_string().contains("junk.avi: cannot open the camera source"), "{e}");
    let e = VideoSource::open("97", 64, 48, 0.01).expect_err("no device 97");
    assert!(e.to_string().starts_with("97: cannot open the camera source"), "{e}");
    // A folder of PNGs: an image of the wrong size is named.
    let f = dir.join("frames");
    std::fs::create_dir_all(&f).expect("folder");
    GrayImage::new(64, 48, 255).save_png(&f.join("a.png")).expect("png");
    GrayImage::new(32, 48, 255).save_png(&f.join("b.png")).expect("png");
    std::fs::write(f.join("c.png"), b"broken").expect("write");
    let mut src = FolderSource::open(&f, 64, 48, 0.01).expect("folder");
    assert_eq!(src.len(), 3);
    assert!(src.capture().is_ok());
    let e = src.capture().expect_err("wrong size");
    assert!(e.to_string().ends_with("b.png: frame 1 is 32x48 but the camera is 64x48"), "{e}");
    let e = src.capture().expect_err("broken");
    assert!(e.to_string().contains("c.png: frame 2 was dropped: ") && e.to_string().contains("cannot decode image"), "{e}");
    let e = src.capture().expect_err("end");
    assert!(e.to_string().ends_with("frames: end of stream after 3 frames"), "{e}");
    let e = FolderSource::open(&dir.join("none"), 64, 48, 0.01).expect_err("no folder");
    assert!(e.to_string().contains("none: cannot open the camera source"), "{e}");
}
