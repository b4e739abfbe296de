//! The closed loop of section 3: camera image → vision → PBVS control →
//! six leg-velocity commands, one frame at a time, every quantity logged.
//!
//! The loop talks to the world through three traits, so that the same code
//! drives the simulated rig here and a real one: a [`CameraSource`]
//! (images with timestamps), a [`PoseSensor`] (image → `camera_from_pattern`;
//! vision's tracker, or any exteroceptive pose sensor) and [`LegActuators`]
//! (six velocity commands). [`SimulatedRig`] is both camera and actuators:
//! the renderer draws the pattern at the simulated robot's true pose, and
//! commands reach the legs one frame late, through the scenario's actuator
//! model (lag, friction, backlash, speed limit).
//!
//! Frames as in the paper: `fixed_from_mobile` is the measured
//! `camera_from_pattern` eye-to-hand (eq. 16) and its inverse eye-in-hand
//! (eq. 17). Times in seconds, lengths in metres, angles in radians.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::{anyhow, Context, Result};
use jointfree_control::{rotation_part, servo_error, translation_part, Command, Controller, Status};
use jointfree_kinematics::robot::{ActuatorModel, SimulatedRobot};
use jointfree_kinematics::{Isometry3, Vector6, LEGS};
use jointfree_render::{PatternLook, Renderer, RobotLook};
use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::{Configuration, GrayImage, Scenario};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// What a simulator knows about the moment a frame was taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTruth {
    pub fixed_from_mobile: Isometry3<f64>,
    pub leg_lengths: [f64; LEGS],
}

/// One camera frame.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    pub index: u64,
    /// Capture time, seconds since the loop's start.
    pub timestamp: f64,
    /// The image; `None` from a source that measures poses without one
    /// (a simulated pose sensor, a laser tracker).
    pub image: Option<GrayImage>,
    /// Ground truth, only from a simulator.
    pub truth: Option<FrameTruth>,
}

/// Where images come from.
pub trait CameraSource {
    /// The next frame (blocks until it is there on a real camera).
    fn capture(&mut self) -> Result<CameraFrame>;
}

/// Where leg velocities go.
pub trait LegActuators {
    /// Sends six leg velocities, m/s. On a simulator this also lets one
    /// control period pass.
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<()>;
}

/// One pose measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// `camera_from_pattern`, or None when nothing reliable was found.
    pub camera_from_pattern: Option<Isometry3<f64>>,
    /// Why there is no pose, when there is none.
    pub failure: Option<String>,
    /// Reprojection RMS of the fit, pixels, where the sensor has one.
    pub reprojection_rms_px: Option<f64>,
    /// Identified dots: pattern index and measured centroid (distorted px).
    pub dots: Vec<(usize, [f64; 2])>,
}

impl Measurement {
    /// No pose, for `reason`.
    pub fn failed(reason: impl Into<String>) -> Self {
        Self { camera_from_pattern: None, failure: Some(reason.into()), reprojection_rms_px: None, dots: Vec::new() }
    }

    /// A pose without image diagnostics.
    pub fn pose(camera_from_pattern: Isometry3<f64>) -> Self {
        Self { camera_from_pattern: Some(camera_from_pattern), failure: None, reprojection_rms_px: None, dots: Vec::new() }
    }
}

/// Image (or frame) → pose.
pub trait PoseSensor {
    fn measure(&mut self, frame: &CameraFrame) -> Measurement;
}

/// How [`VisionSensor`] finds the pattern in each frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VisionMode {
    /// vision's tracker: prediction windows around the last pose, with
    /// detection on the first frame, after a loss, and whenever a tracked
    /// fit looks worse than the recent ones (see [`VisionSensor`]).
    Track,
    /// Detection and identification from scratch in every frame.
    Detect,
}

/// vision's pose of the pattern in each image. Two gates keep a bad fit out
/// of the control law (a wrong pose steers the robot away): a tracked fit
/// whose reprojection RMS passes `relative_gate` times the median of the
/// recent accepted ones (plus 0.001 px) is measured again by detection on
/// the same image; any fit over `max_reprojection_px` counts as no pose.
pub struct VisionSensor {
    tracker: jointfree_vision::Tracker,
    camera: jointfree_scene::Camera,
    pattern: jointfree_scene::Pattern,
    params: jointfree_vision::VisionParams,
    pub mode: VisionMode,
    pub max_reprojection_px: f64,
    pub relative_gate: f64,
    recent_rms: VecDeque<f64>,
    /// Frames where a tracked fit was replaced by a detection.
    pub redetections: usize,
}

impl std::fmt::Debug for VisionSensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VisionSensor")
            .field("mode", &self.mode)
            .field("max_reprojection_px", &self.max_reprojection_px)
            .field("redetections", &self.redetections)
            .finish_non_exhaustive()
    }
}

impl VisionSensor {
    /// Default gate on the reprojection RMS, px: a fit of well-measured
    /// dots is at a few hundredths of a pixel.
    pub const DEFAULT_MAX_REPROJECTION_PX: f64 = 0.1;
    /// A tracked fit this many times worse than the recent median is redone.
    pub const DEFAULT_RELATIVE_GATE: f64 = 2.0;
    const RECENT: usize = 25;

    pub fn new(scenario: &Scenario) -> Self {
        let params = jointfree_vision::VisionParams::default();
        Self {
            tracker: jointfree_vision::Tracker::new(scenario.camera_model(), scenario.pattern(), params.clone()),
            camera: scenario.camera_model(),
            pattern: scenario.pattern(),
            params,
            mode: VisionMode::Track,
            max_reprojection_px: Self::DEFAULT_MAX_REPROJECTION_PX,
            relative_gate: Self::DEFAULT_RELATIVE_GATE,
            recent_rms: VecDeque::new(),
            redetections: 0,
        }
    }

    /// The pose in one image, found from scratch (teach by showing).
    pub fn locate(scenario: &Scenario, image: &GrayImage) -> Result<Isometry3<f64>> {
        let params = jointfree_vision::VisionParams::default();
        let est = jointfree_vision::locate_pattern(image, &scenario.camera_model(), &scenario.pattern(), &params)
            .map_err(|e| anyhow!("{e}"))?;
        Ok(est.camera_from_pattern)
    }

    fn median_recent(&self) -> Option<f64> {
        if self.recent_rms.len() < 5 {
            return None;
        }
        let mut v: Vec<f64> = self.recent_rms.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    }
}

impl PoseSensor for VisionSensor {
    fn measure(&mut self, frame: &CameraFrame) -> Measurement {
        let Some(image) = &frame.image else {
            return Measurement::failed("frame has no image");
        };
        let mut result = match self.mode {
            VisionMode::Track => self.tracker.update(image),
            VisionMode::Detect => jointfree_vision::locate_pattern(image, &self.camera, &self.pattern, &self.params),
        };
        if self.mode == VisionMode::Track {
            if let (Ok(est), Some(median)) = (&result, self.median_recent()) {
                let gate = self.relative_gate * median + 1e-3;
                if est.reprojection_rms_px.is_nan() || est.reprojection_rms_px > gate {
                    // The tracker drifted off (its windows follow its own
                    // last pose): measure this image again from scratch.
                    self.tracker.reset();
                    result = self.tracker.update(image);
                    self.redetections += 1;
                }
            }
        }
        match result {
            Ok(est) if est.reprojection_rms_px.is_nan() || est.reprojection_rms_px > self.max_reprojection_px => {
                // Start the next frame from detection, not from this pose.
                self.tracker.reset();
                Measurement {
                    failure: Some(format!("reprojection RMS {:.3} px over {:.3} px: pose rejected", est.reprojection_rms_px, self.max_reprojection_px)),
                    reprojection_rms_px: Some(est.reprojection_rms_px),
                    dots: est.dots.iter().map(|d| (d.id, [d.centroid.x, d.centroid.y])).collect(),
                    camera_from_pattern: None,
                }
            }
            Ok(est) => {
                self.recent_rms.push_back(est.reprojection_rms_px);
                while self.recent_rms.len() > Self::RECENT {
                    self.recent_rms.pop_front();
                }
                Measurement {
                    camera_from_pattern: Some(est.camera_from_pattern),
                    failure: None,
                    reprojection_rms_px: Some(est.reprojection_rms_px),
                    dots: est.dots.iter().map(|d| (d.id, [d.centroid.x, d.centroid.y])).collect(),
                }
            }
            Err(e) => {
                self.tracker.reset();
                Measurement::failed(e.to_string())
            }
        }
    }
}

/// A simulated pose sensor: the true pose of each frame perturbed by a
/// seeded Gaussian twist of σ `sigma_translation` (m) and `sigma_rotation`
/// (rad) per axis. For runs without the renderer, and for tests of the loop
/// that must not depend on vision.
#[derive(Debug, Clone)]
pub struct NoisyTruthSensor {
    pub sigma_translation: f64,
    pub sigma_rotation: f64,
    pub configuration: Configuration,
    rng: ChaCha8Rng,
}

impl NoisyTruthSensor {
    pub fn new(sigma_translation: f64, sigma_rotation: f64, configuration: Configuration, seed: u64) -> Self {
        Self { sigma_translation, sigma_rotation, configuration, rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl PoseSensor for NoisyTruthSensor {
    fn measure(&mut self, frame: &CameraFrame) -> Measurement {
        let Some(truth) = frame.truth else {
            return Measurement::failed("frame has no ground truth");
        };
        let n: [f64; 6] = std::array::from_fn(|i| {
            let g: f64 = self.rng.sample(StandardNormal);
            g * if i < 3 { self.sigma_translation } else { self.sigma_rotation }
        });
        let noisy = truth.fixed_from_mobile * jointfree_kinematics::se3::exp_twist(&Vector6::from(n));
        let camera_from_pattern = match self.configuration {
            Configuration::EyeToHand => noisy,
            Configuration::EyeInHand => noisy.inverse(),
        };
        Measurement::pose(camera_from_pattern)
    }
}

/// The simulated rig: a [`SimulatedRobot`] with the scenario's true
/// geometry and limits, seen by the renderer (or by no renderer: frames
/// then carry only the truth, for a [`NoisyTruthSensor`]).
pub struct SimulatedRig {
    scenario: Scenario,
    robot: SimulatedRobot,
    renderer: Option<Renderer>,
    look: PatternLook,
    /// Render base, legs and platform too (legs then hide dots).
    robot_look: Option<RobotLook>,
    image: ImageSpec,
    period: f64,
    /// Commands sent but not yet acting (the frame of latency).
    pending: VecDeque<[f64; LEGS]>,
    latency_frames: usize,
    frame_index: u64,
    /// Time spent rendering, seconds, for the benchmark.
    pub render_seconds: f64,
}

impl std::fmt::Debug for SimulatedRig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimulatedRig")
            .field("pose", &self.robot.pose())
            .field("period", &self.period)
            .field("frame_index", &self.frame_index)
            .finish_non_exhaustive()
    }
}

impl SimulatedRig {
    /// A rig of the scenario's true robot at `fixed_from_mobile`, with
    /// actuators `actuators`, one frame of command latency.
    pub fn new(scenario: &Scenario, actuators: ActuatorModel, fixed_from_mobile: Isometry3<f64>, renderer: Option<Renderer>) -> Result<Self> {
        let s = &scenario.servo;
        let robot = SimulatedRobot::new(scenario.true_model(), scenario.true_limits(), actuators, fixed_from_mobile, s.sim_step, scenario.robot.error_seed ^ 0x5E44)
            .context("the servo start pose is not a valid robot state")?;
        Ok(Self {
            scenario: scenario.clone(),
            robot,
            renderer,
            look: PatternLook::from_scenario(scenario),
            robot_look: None,
            image: scenario.image.clone(),
            period: 1.0 / s.frame_rate,
            pending: VecDeque::new(),
            latency_frames: 1,
            frame_index: 0,
            render_seconds: 0.0,
        })
    }

    #[cfg(test)]
    pub fn robot(&self) -> &SimulatedRobot {
        &self.robot
    }

    pub fn period(&self) -> f64 {
        self.period
    }

    /// Renders the whole robot (base, legs, platform) with the pattern, so
    /// that legs hide dots as on a real rig. Eye-to-hand only: the robot is
    /// drawn from a camera fixed to the base.
    pub fn with_full_scene(mut self) -> Result<Self> {
        if self.scenario.camera.configuration != Configuration::EyeToHand {
            return Err(anyhow!("the full-scene render draws the robot from a fixed camera: eye-to-hand scenarios only"));
        }
        self.robot_look = Some(RobotLook::from_scenario(&self.scenario));
        Ok(self)
    }
}

impl CameraSource for SimulatedRig {
    fn capture(&mut self) -> Result<CameraFrame> {
        let fixed_from_mobile = self.robot.pose();
        let truth = FrameTruth { fixed_from_mobile, leg_lengths: self.robot.leg_lengths() };
        let index = self.frame_index;
        self.frame_index += 1;
        let image = match &mut self.renderer {
            Some(r) => {
                let t0 = Instant::now();
                let camera_from_pattern = self.scenario.camera_from_pattern(&fixed_from_mobile);
                let frame = match &self.robot_look {
                    Some(robot) => r.render_scene(&self.look, robot, &camera_from_pattern, &self.image, index),
                    None => r.render_pattern(&self.look, &camera_from_pattern, &self.image, index),
                }
                .map_err(|e| anyhow!("rendering frame {index}: {e}"))?;
                self.render_seconds += t0.elapsed().as_secs_f64();
                Some(frame.image)
            }
            None => None,
        };
        Ok(CameraFrame { index, timestamp: self.robot.time(), image, truth: Some(truth) })
    }
}

impl LegActuators for SimulatedRig {
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<()> {
        self.pending.push_back(*q_dot);
        let acting = if self.pending.len() > self.latency_frames { self.pending.pop_front().unwrap_or([0.0; LEGS]) } else { [0.0; LEGS] };
        self.robot.apply(&acting, self.period).map_err(|e| anyhow!("simulated robot at t = {:.3} s: {e}", self.robot.time()))
    }
}

/// The goal of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Goal {
    /// What the controller servos to, `fixed_from_goal` (a given pose, or
    /// the pose vision measured in a goal image).
    pub fixed_from_goal: Isometry3<f64>,
    /// The true goal where known (simulation with a goal pose): the
    /// reference of the true errors.
    pub true_fixed_from_goal: Option<Isometry3<f64>>,
}

/// Settings of [`run_servo`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    pub configuration: Configuration,
    /// Control period, seconds (the camera's frame period).
    pub period: f64,
    /// Give up after this long (by frame timestamps), seconds.
    pub timeout: f64,
    /// End the run at convergence (otherwise keep regulating until timeout).
    pub stop_when_converged: bool,
    /// Zero commands sent after the end, before the final frame that
    /// measures where the robot came to rest.
    pub rest_frames: usize,
    /// End the run as `stalled` when for this long (seconds) neither the
    /// measured ‖ᵐt_m*‖ nor θ came 1 % below their best before: friction
    /// has stopped the legs short of the tolerances. None: never.
    pub stall_seconds: Option<f64>,
}

/// Whether the measured error made no progress over the last `window` seconds.
fn stalled(records: &[FrameRecord], window: f64) -> bool {
    let Some(now) = records.last().map(|r| r.time) else { return false };
    if now < window {
        return false;
    }
    let (mut before_t, mut before_r) = (f64::INFINITY, f64::INFINITY);
    let (mut recent_t, mut recent_r) = (f64::INFINITY, f64::INFINITY);
    for r in records {
        let Some(s) = r.s else { continue };
        let e = ErrorNorms::of(&s);
        if r.time < now - window {
            before_t = before_t.min(e.translation);
            before_r = before_r.min(e.rotation);
        } else {
            recent_t = recent_t.min(e.translation);
            recent_r = recent_r.min(e.rotation);
        }
    }
    before_t.is_finite() && recent_t.is_finite() && recent_t > 0.99 * before_t && recent_r > 0.99 * before_r
}

/// Everything about one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    pub index: u64,
    pub time: f64,
    /// `fixed_from_mobile` as measured, and as it truly was.
    pub measured: Option<Isometry3<f64>>,
    pub truth: Option<Isometry3<f64>>,
    /// Servo error s (eq. 10) from the measurement, and the true one.
    pub s: Option<Vector6<f64>>,
    pub s_true: Option<Vector6<f64>>,
    pub lambda: f64,
    pub q_dot: [f64; LEGS],
    pub saturation: f64,
    pub condition: f64,
    /// True leg lengths, and what the controller's model gives at the measured pose.
    pub leg_lengths_true: Option<[f64; LEGS]>,
    pub leg_lengths_model: Option<[f64; LEGS]>,
    /// The controller's status; None on the final rest frame, where no controller ran.
    pub status: Option<Status>,
    pub vision_failure: Option<String>,
    pub reprojection_rms_px: Option<f64>,
    /// Identified dots (pattern index, distorted px).
    pub dots: Vec<(usize, [f64; 2])>,
    /// Wall time of this frame's vision and control, seconds.
    pub vision_seconds: f64,
    pub control_seconds: f64,
}

/// A translation norm and a rotation angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorNorms {
    pub translation: f64,
    pub rotation: f64,
}

impl ErrorNorms {
    pub fn of(s: &Vector6<f64>) -> Self {
        Self { translation: translation_part(s).norm(), rotation: rotation_part(s).norm() }
    }
}

/// The outcome of a run: its frames and its summary.
#[derive(Debug, Clone)]
pub struct ServoRun {
    pub records: Vec<FrameRecord>,
    /// The frame taken after the legs came to rest.
    pub final_frame: Option<FrameRecord>,
    pub converged: bool,
    /// `converged`, `timeout`, `stalled`, `pose_lost` (timed out with the pattern lost), a safety stop's name, or `error`.
    pub stopped_because: String,
    /// The safety stop's or error's full message.
    pub detail: Option<String>,
    /// Frames the controller ran.
    pub iterations: usize,
    pub simulated_s: f64,
    pub wall_s: f64,
}

impl ServoRun {
    fn first_with<T>(&self, f: impl Fn(&FrameRecord) -> Option<T>) -> Option<T> {
        self.records.iter().find_map(&f)
    }

    fn last_with<T>(&self, f: impl Fn(&FrameRecord) -> Option<T>) -> Option<T> {
        self.final_frame.iter().chain(self.records.iter().rev()).find_map(&f)
    }

    pub fn initial_measured(&self) -> Option<ErrorNorms> {
        self.first_with(|r| r.s.map(|s| ErrorNorms::of(&s)))
    }

    pub fn initial_true(&self) -> Option<ErrorNorms> {
        self.first_with(|r| r.s_true.map(|s| ErrorNorms::of(&s)))
    }

    pub fn final_measured(&self) -> Option<ErrorNorms> {
        self.last_with(|r| r.s.map(|s| ErrorNorms::of(&s)))
    }

    pub fn final_true(&self) -> Option<ErrorNorms> {
        self.last_with(|r| r.s_true.map(|s| ErrorNorms::of(&s)))
    }
}

/// fixed_from_mobile of a measured camera_from_pattern (eq. 16-17).
pub fn fixed_from_camera_pose(configuration: Configuration, camera_from_pattern: &Isometry3<f64>) -> Isometry3<f64> {
    match configuration {
        Configuration::EyeToHand => *camera_from_pattern,
        Configuration::EyeInHand => camera_from_pattern.inverse(),
    }
}

/// Runs the loop until convergence, a safety stop, the timeout or an error
/// of the rig. An error does not lose the frames: it ends the run with
/// `stopped_because = "error"` and its message in `detail`. `on_frame`
/// sees every record with its camera frame as it is made (progress, live
/// logs), the final rest frame included.
pub fn run_servo<R, P>(rig: &mut R, sensor: &mut P, controller: &mut Controller, goal: &Goal, config: &LoopConfig, mut on_frame: impl FnMut(&FrameRecord, &CameraFrame)) -> ServoRun
where
    R: CameraSource + LegActuators + ?Sized,
    P: PoseSensor + ?Sized,
{
    let wall = Instant::now();
    let mut run = ServoRun {
        records: Vec::new(),
        final_frame: None,
        converged: false,
        stopped_because: "timeout".into(),
        detail: None,
        iterations: 0,
        simulated_s: 0.0,
        wall_s: 0.0,
    };
    let mut t0 = None;
    loop {
        let frame = match rig.capture() {
            Ok(f) => f,
            Err(e) => {
                run.stopped_because = "error".into();
                run.detail = Some(format!("{e:#}"));
                break;
            }
        };
        let start = *t0.get_or_insert(frame.timestamp);
        let time = frame.timestamp - start;
        if time > config.timeout + 1e-9 {
            break;
        }
        let (record, cmd) = frame_step(&frame, time, sensor, Some(controller), goal, config);
        run.iterations += 1;
        run.simulated_s = time;
        on_frame(&record, &frame);
        run.records.push(record);
        let cmd = cmd.unwrap_or_else(unreachable_command);
        match cmd.status {
            Status::Converged => {
                run.converged = true;
                if config.stop_when_converged {
                    run.stopped_because = "converged".into();
                    break;
                }
            }
            Status::Stopped(reason) => {
                run.stopped_because = reason.as_str().into();
                run.detail = Some(reason.to_string());
                break;
            }
            _ => run.converged = false,
        }
        if let Some(w) = config.stall_seconds {
            if !run.converged && stalled(&run.records, w) {
                run.stopped_because = "stalled".into();
                run.detail = Some(format!("no progress of the measured error in the last {w} s"));
                break;
            }
        }
        if let Err(e) = rig.send(&cmd.q_dot) {
            run.stopped_because = "error".into();
            run.detail = Some(format!("{e:#}"));
            break;
        }
    }
    // A run that times out with the pattern lost ends for that reason: say so.
    if run.stopped_because == "timeout" {
        if let Some(r) = run.records.last().filter(|r| matches!(r.status, Some(Status::PoseLost { .. }))) {
            let missing = run.records.iter().rev().take_while(|r| r.measured.is_none()).count();
            run.stopped_because = "pose_lost".into();
            run.detail = Some(format!("no pose in the last {missing} frames, legs stopped: {}", r.vision_failure.as_deref().unwrap_or("no measurement")));
        }
    }
    // Bring the legs to rest and look where the robot ended.
    if run.stopped_because != "error" {
        let mut rest_ok = true;
        for _ in 0..config.rest_frames.max(1) {
            if let Err(e) = rig.send(&[0.0; LEGS]) {
                run.detail = Some(format!("stopping the legs: {e:#}"));
                rest_ok = false;
                break;
            }
        }
        if rest_ok {
            if let Ok(frame) = rig.capture() {
                let time = frame.timestamp - t0.unwrap_or(frame.timestamp);
                let (record, _) = frame_step(&frame, time, sensor, None, goal, config);
                on_frame(&record, &frame);
                run.final_frame = Some(record);
            }
        }
    }
    run.wall_s = wall.elapsed().as_secs_f64();
    run
}

fn unreachable_command() -> Command {
    // frame_step always returns a command when given a controller.
    Command::rest(Status::PoseLost { missing: 0 })
}

/// One frame: measure, control (when a controller is given), record.
fn frame_step<P: PoseSensor + ?Sized>(
    frame: &CameraFrame,
    time: f64,
    sensor: &mut P,
    controller: Option<&mut Controller>,
    goal: &Goal,
    config: &LoopConfig,
) -> (FrameRecord, Option<Command>) {
    let tv = Instant::now();
    let m = sensor.measure(frame);
    let vision_seconds = tv.elapsed().as_secs_f64();
    let measured = m.camera_from_pattern.map(|p| fixed_from_camera_pose(config.configuration, &p));
    let tc = Instant::now();
    let cmd = controller.map(|c| c.step(measured.as_ref(), config.period));
    let control_seconds = tc.elapsed().as_secs_f64();
    let truth = frame.truth.map(|t| t.fixed_from_mobile);
    let s_true = match (truth, goal.true_fixed_from_goal) {
        (Some(t), Some(g)) => Some(servo_error(&t, &g)),
        _ => None,
    };
    let record = FrameRecord {
        index: frame.index,
        time,
        measured,
        truth,
        s: cmd.and_then(|c| c.s).or_else(|| measured.map(|p| servo_error(&p, &goal.fixed_from_goal))),
        s_true,
        lambda: cmd.map_or(0.0, |c| c.lambda),
        q_dot: cmd.map_or([0.0; LEGS], |c| c.q_dot),
        saturation: cmd.map_or(1.0, |c| c.saturation),
        condition: cmd.map_or(f64::NAN, |c| c.condition),
        leg_lengths_true: frame.truth.map(|t| t.leg_lengths),
        leg_lengths_model: cmd.and_then(|c| c.model_leg_lengths),
        status: cmd.map(|c| c.status),
        vision_failure: m.failure,
        reprojection_rms_px: m.reprojection_rms_px,
        dots: m.dots,
        vision_seconds,
        control_seconds,
    };
    (record, cmd)
}

/// The record's status name; `rest` for the frame after the run.
pub fn status_name(r: &FrameRecord) -> &'static str {
    r.status.as_ref().map_or("rest", Status::as_str)
}

/// The per-frame log as CSV (one header line, one row per frame; the
/// final rest frame last with status `rest`), written atomically.
pub fn write_csv(run: &ServoRun, path: &Path) -> Result<()> {
    let mut out = String::new();
    out.push_str("frame,time_s,status,t_err_m,r_err_rad,t_err_true_m,r_err_true_rad,lambda,saturation,condition");
    for k in ["tx", "ty", "tz", "rx", "ry", "rz"] {
        let _ = write!(out, ",meas_{k}");
    }
    for k in ["tx", "ty", "tz", "rx", "ry", "rz"] {
        let _ = write!(out, ",true_{k}");
    }
    for i in 0..LEGS {
        let _ = write!(out, ",qdot{i}");
    }
    for i in 0..LEGS {
        let _ = write!(out, ",q_true{i}");
    }
    for i in 0..LEGS {
        let _ = write!(out, ",q_model{i}");
    }
    out.push_str(",reproj_rms_px,vision_ms,control_us,vision_failure\n");
    let num = |v: Option<f64>| v.filter(|x| x.is_finite()).map(|x| format!("{x:.9e}")).unwrap_or_default();
    let pose6 = |p: Option<Isometry3<f64>>| -> Vec<Option<f64>> {
        match p {
            Some(p) => {
                let r = p.rotation.scaled_axis();
                let t = p.translation.vector;
                vec![Some(t.x), Some(t.y), Some(t.z), Some(r.x), Some(r.y), Some(r.z)]
            }
            None => vec![None; 6],
        }
    };
    for (r, status) in run.records.iter().chain(run.final_frame.iter()).map(|r| (r, status_name(r))) {
        let e = r.s.map(|s| ErrorNorms::of(&s));
        let et = r.s_true.map(|s| ErrorNorms::of(&s));
        let mut cells: Vec<String> = vec![
            r.index.to_string(),
            format!("{:.6}", r.time),
            status.to_string(),
            num(e.map(|e| e.translation)),
            num(e.map(|e| e.rotation)),
            num(et.map(|e| e.translation)),
            num(et.map(|e| e.rotation)),
            num(Some(r.lambda)),
            num(Some(r.saturation)),
            num(Some(r.condition)),
        ];
        cells.extend(pose6(r.measured).into_iter().map(num));
        cells.extend(pose6(r.truth).into_iter().map(num));
        cells.extend(r.q_dot.iter().map(|v| num(Some(*v))));
        cells.extend((0..LEGS).map(|i| num(r.leg_lengths_true.map(|q| q[i]))));
        cells.extend((0..LEGS).map(|i| num(r.leg_lengths_model.map(|q| q[i]))));
        cells.push(num(r.reprojection_rms_px));
        cells.push(format!("{:.4}", r.vision_seconds * 1e3));
        cells.push(format!("{:.2}", r.control_seconds * 1e6));
        // Quote the failure text: it may hold commas.
        cells.push(r.vision_failure.as_ref().map(|f| format!("\"{}\"", f.replace('"', "'"))).unwrap_or_default());
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    jointfree_scene::write_atomic(path, out.as_bytes()).with_context(|| format!("writing the servo log {}", path.display()))
}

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
    let mut sensor = VisionSensor::new(scenario);
    let config = jointfree_control::ControllerConfig {
        max_leg_speed: scenario.servo.max_leg_speed,
        // The benchmark times frames, it does not stop at the goal.
        tolerance_translation: 1e-12,
        tolerance_rotation: 1e-12,
        ..Default::default()
    };
    let mut controller = Controller::new(scenario.nominal_model(), goal, config)?;
    let loop_config = LoopConfig {
        configuration: scenario.camera.configuration,
        period: rig.period(),
        timeout: frames.saturating_sub(1) as f64 * rig.period(),
        stop_when_converged: false,
        rest_frames: 1,
        stall_seconds: None,
    };
    let g = Goal { fixed_from_goal: goal, true_fixed_from_goal: Some(goal) };
    // One frame first: adapter warm-up and pipeline creation are not the loop.
    let _ = rig.capture()?;
    rig.render_seconds = 0.0;
    let run = run_servo(&mut rig, &mut sensor, &mut controller, &g, &loop_config, |_, _| {});
    if run.stopped_because == "error" {
        return Err(anyhow!("loop benchmark failed: {}", run.detail.unwrap_or_default()));
    }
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

// An explicit path, so that benches/servo_loop.rs can include this file.
#[cfg(test)]
#[path = "servo_loop/tests.rs"]
pub(crate) mod tests;
