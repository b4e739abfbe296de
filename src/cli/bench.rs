//! `jointfree bench`: the render, vision, calibration and loop benchmarks in
//! one run, each beside a baseline measured in the same run, as one table
//! (or one JSON object, keys naming figure and unit).

use anyhow::{anyhow, Result};
use jointfree_kinematics::se3::exp_twist;
use jointfree_render::{BenchOptions, PatternLook, Renderer, RobotLook};
use serde_json::{json, Map, Value};

/// Arguments of `jointfree bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario TOML file, or a built-in name (`default`, `dense`, `sharp`).
    #[arg(long)]
    scenario: Option<std::path::PathBuf>,
    /// Frames per render figure.
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Images for the vision figures.
    #[arg(long, default_value_t = 40)]
    images: usize,
    /// Closed-loop iterations for the loop figure.
    #[arg(long, default_value_t = 300)]
    loop_frames: usize,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    json: bool,
}

/// A speed figure for `jointfree report` (recorded when
/// `JOINTFREE_FIGURES` names a file; see scripts/report).
fn speed(key: &str, what: &str, v: f64, unit: &str) -> jointfree_figures::Figure {
    jointfree_figures::Figure::new(format!("speed.{key}"), v, "`jointfree bench`").what(what).unit(unit)
}

/// A figure for the JSON object; a non-finite one is written as null.
fn put(out: &mut Map<String, Value>, key: &str, v: f64) {
    out.insert(key.into(), json!(if v.is_finite() { Some(v) } else { None }));
}

pub fn run(args: Args) -> Result<()> {
    let s = super::load_scenario(args.scenario.as_deref())?;
    let camera = s.camera_model();
    let look = PatternLook::from_scenario(&s);
    let robot = RobotLook::from_scenario(&s);
    let mut rows: Vec<(&str, String, f64, &str)> = Vec::new();
    let mut out = Map::new();

    tracing::info!("render benchmark");
    let mut renderer = Renderer::new(&camera).map_err(|e| anyhow!("bench needs a wgpu adapter: {e}"))?;
    let (goal, _) = s.servo_poses();
    let cp = s.camera_from_pattern(&goal);
    let opts = BenchOptions { frames: args.frames.max(1), ..BenchOptions::default() };
    let r = jointfree_render::bench_fps(&mut renderer, &look, &robot, &cp, &opts)?;
    put(&mut out, "render_pattern_fps", r.pattern_fps);
    put(&mut out, "render_pattern_noisy_fps", r.pattern_noisy_fps);
    put(&mut out, "render_scene_fps", r.scene_fps);
    put(&mut out, "render_readback_fps", r.readback_fps);
    put(&mut out, "baseline_render_fps", r.baseline_single_disc_fps);
    put(&mut out, "baseline_render_all_dots_fps", r.baseline_fps);
    put(&mut out, "render_speedup", r.pattern_fps / r.baseline_single_disc_fps);
    rows.push(("render", format!("pattern only, {}x{}, exact AA, read-back", r.width, r.height), r.pattern_fps, "fps"));
    rows.push(("render", "pattern + read/shot noise".into(), r.pattern_noisy_fps, "fps"));
    rows.push(("render", "full scene, blur + noise".into(), r.scene_fps, "fps"));
    rows.push(("render", "baseline: full-frame 8x8 supersampling, one disc".into(), r.baseline_single_disc_fps, "fps"));
    rows.push(("render", "baseline: full-frame 8x8 supersampling, all dots".into(), r.baseline_fps, "fps"));
    rows.push(("render", "speed-up over the one-disc baseline".into(), r.pattern_fps / r.baseline_single_disc_fps, "x"));
    speed("render.pattern", &format!("render: pattern only, {}x{}, exact AA, read-back", r.width, r.height), r.pattern_fps, "fps")
        .digits(0)
        .baseline("naive full-frame 8x8 supersampling of one disc", r.baseline_single_disc_fps)
        .goal_at_least(500.0)
        .record();
    speed("render.scene", "render: full scene (legs, platform, base) with blur and noise", r.scene_fps, "fps").digits(0).goal_at_least(100.0).record();

    tracing::info!("vision benchmark");
    // Frames of the pattern moving along the servo task's path from its
    // start, at the scenario's noise: 0.47 mm and 1.6 mrad a frame (the
    // path in 200 frames, about the loop's pace), so that tracking runs
    // from the previous frame's pose as in the loop.
    let (_, start) = s.servo_poses();
    let step = jointfree_kinematics::se3::log_pose(&(start.inverse() * goal)) / 200.0;
    // The path's frames and their true poses, rendered with `image`.
    let mut path_frames = |image: &jointfree_scene::scenario::ImageSpec| -> Result<(Vec<jointfree_scene::GrayImage>, Vec<_>)> {
        let (mut images, mut truth) = (Vec::new(), Vec::new());
        for k in 0..args.images.max(2) {
            let cp = s.camera_from_pattern(&(start * exp_twist(&(step * k as f64))));
            images.push(renderer.render_pattern(&look, &cp, image, k as u64)?.image);
            truth.push(cp);
        }
        Ok((images, truth))
    };
    let (images, truth) = path_frames(&s.image)?;
    let v = jointfree_vision::bench::bench_figures(&images, &truth, &camera, &s.pattern(), 3);
    put(&mut out, "vision_detect_ms", v.detect_ms);
    put(&mut out, "vision_track_ms", v.track_ms);
    put(&mut out, "baseline_vision_ms", v.baseline_ms);
    put(&mut out, "vision_detect_translation_rms_m", v.detect_translation_rms_m);
    put(&mut out, "vision_detect_rotation_rms_rad", v.detect_rotation_rms_rad);
    put(&mut out, "baseline_vision_translation_rms_m", v.baseline_translation_rms_m);
    put(&mut out, "baseline_vision_rotation_rms_rad", v.baseline_rotation_rms_rad);
    let (gain_t, gain_r) = v.accuracy_gain();
    rows.push(("vision", format!("detection mode ({} of {} posed)", v.detect_posed, v.frames), v.detect_ms, "ms"));
    rows.push(("vision", format!("tracking mode ({} posed)", v.track_posed), v.track_ms, "ms"));
    rows.push(("vision", format!("baseline: SimpleBlobDetector + solvePnP ({} posed)", v.baseline_posed), v.baseline_ms, "ms"));
    rows.push(("vision", "detection speed-up over the baseline".into(), v.detect_speedup(), "x"));
    rows.push(("vision", "pose error, detection mode".into(), v.detect_translation_rms_m * 1e6, "µm RMS"));
    rows.push(("vision", "pose error, baseline".into(), v.baseline_translation_rms_m * 1e6, "µm RMS"));
    rows.push(("vision", "accuracy gain over the baseline (translation, rotation)".into(), gain_t.min(gain_r), "x (min)"));
    let base = "SimpleBlobDetector + solvePnP ITERATIVE";
    speed("vision.detect", &format!("vision: detection mode, {} dots, one core, {} frames of the moving pattern (the servo path)", s.pattern().dots.len(), v.frames), v.detect_ms, "ms")
        .baseline(base, v.baseline_ms)
        .goal_at_most(1.0)
        .record();
    speed("vision.track", "vision: tracking mode, one core, each frame from the tracker's pose of the previous frame", v.track_ms, "ms")
        .baseline(base, v.baseline_ms)
        .goal_at_most(0.2)
        .record();
    speed("vision.pose_error", "vision: pose error on the same frames, detection mode", v.detect_translation_rms_m * 1e6, "µm RMS")
        .digits(2)
        .baseline(base, v.baseline_translation_rms_m * 1e6)
        .record();

    // The same path through an ideal lens (no blur, vignetting or shot
    // noise: the `sharp` scenario's camera), against the scenario's frames
    // above: what the blurred-edge fit and the brightness field cost.
    let sharp = jointfree_scene::scenario::ImageSpec { blur_sigma: 0.0, vignetting: 0.0, full_well: 0.0, ..s.image.clone() };
    let (simages, struth) = path_frames(&sharp)?;
    let vs = jointfree_vision::bench::bench_figures(&simages, &struth, &camera, &s.pattern(), 3);
    put(&mut out, "vision_sharp_detect_ms", vs.detect_ms);
    put(&mut out, "vision_sharp_track_ms", vs.track_ms);
    put(&mut out, "baseline_vision_sharp_ms", vs.baseline_ms);
    put(&mut out, "vision_sharp_translation_rms_m", vs.detect_translation_rms_m);
    rows.push(("vision", "ideal lens: detection mode".into(), vs.detect_ms, "ms"));
    rows.push(("vision", "ideal lens: tracking mode".into(), vs.track_ms, "ms"));
    rows.push(("vision", "ideal lens: baseline".into(), vs.baseline_ms, "ms"));
    speed("vision.sharp_detect", "vision: the same path through an ideal lens (no blur, vignetting or shot noise), detection mode", vs.detect_ms, "ms")
        .baseline(base, vs.baseline_ms)
        .goal_at_most(1.0)
        .note(format!("{:.2}x the scenario's frames' detection", vs.detect_ms / v.detect_ms))
        .record();
    speed("vision.sharp_track", "vision: the same ideal-lens frames, tracking mode", vs.track_ms, "ms")
        .baseline(base, vs.baseline_ms)
        .goal_at_most(0.2)
        .note(format!("{:.2}x the scenario's frames' tracking; pose error {:.2} µm RMS", vs.track_ms / v.track_ms, vs.detect_translation_rms_m * 1e6))
        .record();

    // The goal's second size: 30 dots (6 x 5, one marker) through a
    // 1600x1200 camera on the same rig, path and image effects.
    let wide = s.with_30_dots()?;
    let wcamera = wide.camera_model();
    let wlook = PatternLook::from_scenario(&wide);
    let mut wrenderer = Renderer::new(&wcamera).map_err(|e| anyhow!("bench needs a wgpu adapter: {e}"))?;
    let (mut wimages, mut wtruth) = (Vec::new(), Vec::new());
    for k in 0..args.images.max(2) {
        let cp = wide.camera_from_pattern(&(start * exp_twist(&(step * k as f64))));
        wimages.push(wrenderer.render_pattern(&wlook, &cp, &wide.image, k as u64)?.image);
        wtruth.push(cp);
    }
    let vw = jointfree_vision::bench::bench_figures(&wimages, &wtruth, &wcamera, &wide.pattern(), 3);
    put(&mut out, "vision_30_detect_ms", vw.detect_ms);
    put(&mut out, "vision_30_track_ms", vw.track_ms);
    put(&mut out, "baseline_vision_30_ms", vw.baseline_ms);
    put(&mut out, "vision_30_translation_rms_m", vw.detect_translation_rms_m);
    rows.push(("vision", format!("30 dots, {}x{}: detection mode ({} of {} posed)", wcamera.width, wcamera.height, vw.detect_posed, vw.frames), vw.detect_ms, "ms"));
    rows.push(("vision", format!("30 dots, {}x{}: tracking mode ({} posed)", wcamera.width, wcamera.height, vw.track_posed), vw.track_ms, "ms"));
    rows.push(("vision", format!("30 dots, {}x{}: baseline ({} posed)", wcamera.width, wcamera.height, vw.baseline_posed), vw.baseline_ms, "ms"));
    speed("vision.detect_30", &format!("vision: detection mode, 30 dots at {}x{}, one core, the same path and image effects", wcamera.width, wcamera.height), vw.detect_ms, "ms")
        .baseline(base, vw.baseline_ms)
        .goal_at_most(2.0)
        .note(format!("{} of {} frames posed; pose error {:.2} µm RMS", vw.detect_posed, vw.frames, vw.detect_translation_rms_m * 1e6))
        .record();
    // Its own row, so that the report gives its spread over runs (a note
    // keeps one run's).
    speed("vision.track_30", "vision: the same 30-dot frames, tracking mode", vw.track_ms, "ms").baseline(base, vw.baseline_ms).record();

    tracing::info!("calibration benchmark");
    let c = jointfree_calib::bench::run(7)?;
    for (k, val) in c.entries() {
        put(&mut out, k, val);
    }
    rows.push(("calib", "solve, 64 poses x 6 legs".into(), c.calib_solve_ms, "ms"));
    rows.push(("calib", "solve with pose covariances (coupled GLS)".into(), c.calib_solve_coupled_ms, "ms"));
    rows.push(("calib", "solve, 1000 poses x 6 legs".into(), c.calib_solve_1000_ms, "ms"));
    rows.push(("calib", "baseline: finite-difference Jacobians".into(), c.baseline_fd_ms, "ms"));
    rows.push(("calib", "baseline: literal eq. 30 over all pairs".into(), c.baseline_eq30_pairs_ms, "ms"));
    speed("calib.solve", "calib: solve, 64 poses x 6 legs", c.calib_solve_ms, "ms")
        .baseline("literal eq. 30 over all 992 pairs", c.baseline_eq30_pairs_ms)
        .goal_at_most(5.0)
        .record();
    speed("calib.solve_coupled", "calib: the same with pose covariances (coupled GLS)", c.calib_solve_coupled_ms, "ms").goal_at_most(5.0).record();
    speed("calib.solve_1000", "calib: solve, 1000 poses x 6 legs", c.calib_solve_1000_ms, "ms").record();

    tracing::info!("closed-loop benchmark");
    drop(renderer);
    let l = crate::loop_bench::bench_loop(&s, args.loop_frames.max(10), false)?;
    put(&mut out, "loop_hz", l.loop_hz);
    put(&mut out, "loop_render_ms", l.render_ms);
    put(&mut out, "loop_vision_ms", l.vision_ms);
    put(&mut out, "loop_control_us", l.control_us);
    rows.push(("loop", "closed loop, pattern-only render + tracking".into(), l.loop_hz, "Hz"));
    rows.push(("loop", "  of which render".into(), l.render_ms, "ms"));
    rows.push(("loop", "  of which vision".into(), l.vision_ms, "ms"));
    rows.push(("loop", "  of which control".into(), l.control_us, "µs"));
    // The same loop on images without the image effects: what the render
    // costs when it only draws the dots (the blur and noise pass is a
    // full-frame pass).
    let mut clean = s.clone();
    clean.image = jointfree_scene::scenario::ImageSpec { read_noise: 0.0, full_well: 0.0, blur_sigma: 0.0, vignetting: 0.0, ..s.image.clone() };
    let nf = crate::loop_bench::bench_loop(&clean, args.loop_frames.max(10), false)?;
    put(&mut out, "loop_noise_free_hz", nf.loop_hz);
    rows.push(("loop", "closed loop, pattern-only render without blur, noise or vignetting".into(), nf.loop_hz, "Hz"));
    let remote = crate::loop_bench::bench_remote_loop(&s, args.loop_frames.max(10))?;
    put(&mut out, "remote_loop_hz", remote.loop_hz);
    put(&mut out, "remote_latency_p50_ms", remote.latency_p50_ms);
    put(&mut out, "remote_latency_p99_ms", remote.latency_p99_ms);
    rows.push(("loop", "closed loop, rig in another thread over the rig protocol (TCP loopback)".into(), remote.loop_hz, "Hz"));
    rows.push(("loop", "  capture to command at the rig, median".into(), remote.latency_p50_ms, "ms"));
    rows.push(("loop", "  capture to command at the rig, 99th percentile".into(), remote.latency_p99_ms, "ms"));
    let full = crate::loop_bench::bench_loop(&s, (args.loop_frames / 3).max(10), true)?;
    put(&mut out, "loop_full_scene_hz", full.loop_hz);
    rows.push(("loop", "closed loop, full-scene render + tracking".into(), full.loop_hz, "Hz"));
    out.insert("adapter".into(), Value::String(r.adapter.clone()));
    speed("loop.noisy", "loop: closed loop, pattern-only render + tracking, with the scenario's image effects (blur, read and shot noise, vignetting)", l.loop_hz, "Hz")
        .digits(0)
        .note(format!("render {:.2} ms, vision {:.2} ms, control {:.0} µs a frame", l.render_ms, l.vision_ms, l.control_us))
        .record();
    speed("loop.noise_free", "loop: the same, images without blur, noise or vignetting (the render draws only the dots)", nf.loop_hz, "Hz").digits(0).goal_at_least(300.0).record();
    speed("loop.remote", "loop: the same against a rig in another thread over the rig protocol (TCP loopback, lock-step)", remote.loop_hz, "Hz")
        .digits(0)
        .baseline("the in-process loop", l.loop_hz)
        .note(format!("capture to command at the rig {:.2} ms median, {:.2} ms 99th percentile", remote.latency_p50_ms, remote.latency_p99_ms))
        .record();
    speed("loop.full_scene", "loop: closed loop, full-scene render + tracking", full.loop_hz, "Hz").digits(0).record();

    if args.json {
        println!("{}", serde_json::to_string_pretty(&Value::Object(out))?);
    } else {
        println!("jointfree bench — scenario `{}`, adapter {}", s.name, r.adapter);
        println!("{:<7} {:<58} {:>12}  unit", "stage", "figure", "value");
        for (stage, what, v, unit) in rows {
            println!("{stage:<7} {what:<58} {v:>12.3}  {unit}");
        }
    }
    Ok(())
}
