//! The closed loop's rate on the simulated rig (`jointfree bench`, `servo --bench`).

use anyhow::{anyhow, Result};
use jointfree_control::Controller;
use jointfree_render::Renderer;
use jointfree_kinematics::Isometry3;
use jointfree_rig::{run_servo, CameraSource, Goal, LoopConfig, Outcome, RigIo, ServoRun, SimulatedRig, VisionSensor};
use jointfree_scene::Scenario;

/// Closed-loop rate of the simulated rig, rendering included.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopBench {
    pub frames: usize,
    /// Frames per wall-clock second, whole loop (render, vision, control, robot).
    pub loop_hz: f64,
    pub render_ms: f64,
    pub vision_ms: f64,
    pub control_us: f64,
    /// The rest: the simulated robot (actuators and forward kinematics) and bookkeeping.
    pub other_ms: f64,
}

/// `frames` iterations of the scenario's servo task from `rig`'s frames:
/// vision's tracker, the nominal model, tolerances that never stop it (the
/// benchmarks time frames, they do not stop at the goal).
fn timed_run(scenario: &Scenario, rig: &mut dyn RigIo, goal: Isometry3<f64>, period: f64, frames: usize) -> Result<ServoRun> {
    let mut sensor = VisionSensor::new(scenario);
    let config = jointfree_control::ControllerConfig { max_leg_speed: scenario.servo.max_leg_speed, tolerance_translation: 1e-12, tolerance_rotation: 1e-12, ..Default::default() };
    let mut controller = Controller::new(scenario.nominal_model(), goal, config)?;
    let loop_config = LoopConfig { configuration: scenario.camera.configuration, period, timeout: frames.saturating_sub(1) as f64 * period, stop_when_converged: false, rest_frames: 1, stall_seconds: None };
    let g = Goal { fixed_from_goal: goal, true_fixed_from_goal: Some(goal) };
    let run = run_servo(rig, &mut sensor, &mut controller, &g, &loop_config, |_, _| {});
    match &run.outcome {
        Outcome::Error(e) => Err(anyhow!("{e}")),
        _ => Ok(run),
    }
}

/// Runs `frames` closed-loop iterations of the scenario's servo task with
/// vision's tracker on the pattern-only render (or, `full_scene`, the whole
/// robot), and times them (for `jointfree bench`: `loop_hz`).
pub fn bench_loop(scenario: &Scenario, frames: usize, full_scene: bool) -> Result<LoopBench> {
    let renderer = Renderer::new(&scenario.camera_model()).map_err(|e| anyhow!("no renderer for the loop benchmark: {e}"))?;
    let (goal, start) = scenario.servo_poses();
    let mut rig = SimulatedRig::new(scenario, scenario.actuators, start, Some(renderer))?;
    if full_scene {
        rig = rig.with_full_scene()?;
    }
    // One frame first: adapter warm-up and pipeline creation are not the loop.
    let _ = rig.capture()?;
    rig.render_seconds = 0.0;
    let period = rig.period();
    let run = timed_run(scenario, &mut rig, goal, period, frames).map_err(|e| anyhow!("loop benchmark failed: {e}"))?;
    let n = run.records.len().max(1);
    let vision: f64 = run.records.iter().map(|r| r.vision_seconds).sum();
    let control: f64 = run.records.iter().map(|r| r.control_seconds).sum();
    // The rest frame's render is in render_seconds too; scale to the loop frames.
    let render = rig.render_seconds * n as f64 / (n + 1) as f64;
    let wall = run.wall_s;
    Ok(LoopBench {
        frames: n,
        loop_hz: n as f64 / wall,
        render_ms: render / n as f64 * 1e3,
        vision_ms: vision / n as f64 * 1e3,
        control_us: control / n as f64 * 1e6,
        other_ms: (wall - render - vision - control).max(0.0) / n as f64 * 1e3,
    })
}

/// The same loop with the simulated rig in another thread behind the rig
/// protocol on the loopback interface: what the process boundary costs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RemoteLoopBench {
    pub frames: usize,
    pub loop_hz: f64,
    /// Wall time from a frame's capture (its image rendered) on the rig to
    /// the command answering it received by the rig, ms: median and 99th percentile.
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
}

/// Runs `frames` iterations of the pattern-only loop against a rig served
/// in a thread (lock-step, watchdog off in effect), and times them.
pub fn bench_remote_loop(scenario: &Scenario, frames: usize) -> Result<RemoteLoopBench> {
    let (goal, start) = scenario.servo_poses();
    let server = jointfree_rig::RigServer::bind("127.0.0.1:0")?;
    let addr = server.local_addr()?.to_string();
    let rig_scenario = scenario.clone();
    let rig_thread = std::thread::spawn(move || -> Result<jointfree_rig::ServeSummary> {
        let renderer = Renderer::new(&rig_scenario.camera_model()).map_err(|e| anyhow!("no renderer for the remote loop benchmark: {e}"))?;
        let mut rig = SimulatedRig::new(&rig_scenario, rig_scenario.actuators, start, Some(renderer))?;
        // Pipeline creation is not the loop.
        let _ = rig.capture()?;
        let options = jointfree_rig::ServeOptions { watchdog: Some(std::time::Duration::from_secs(10)), once: true, rest_frames: 1, ..Default::default() };
        Ok(server.serve(&mut rig, &options, |_| {})?)
    });
    let mut remote = jointfree_rig::RemoteRig::connect(&addr, "jointfree bench")?;
    let period = remote.welcome().frame_period_s;
    let run = timed_run(scenario, &mut remote, goal, period, frames);
    remote.leave("benchmark done");
    drop(remote);
    let summary = rig_thread.join().map_err(|_| anyhow!("the benchmark's rig thread panicked"))??;
    let run = run.map_err(|e| anyhow!("remote loop benchmark failed: {e}"))?;
    let pct = |p: f64| summary.latency_quantile_ms(p).unwrap_or(f64::NAN);
    let n = run.records.len().max(1);
    Ok(RemoteLoopBench { frames: n, loop_hz: n as f64 / run.wall_s, latency_p50_ms: pct(0.5), latency_p99_ms: pct(0.99) })
}
