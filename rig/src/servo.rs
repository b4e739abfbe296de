//! The loop itself: one frame at a time, measure → control → command, every
//! quantity recorded.

use std::time::Instant;

use jointfree_control::{rotation_part, servo_error, translation_part, Command, Controller, ServoModel, Status, StopReason};
use jointfree_kinematics::{Isometry3, Matrix6, Vector6, LEGS};
use jointfree_scene::Configuration;

use crate::{CameraFrame, CameraSource, LegActuators, PoseSensor, SensorPose};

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
fn stalled<const N: usize>(records: &[FrameRecord<N>], window: f64) -> bool {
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

/// Everything about one frame, of a mechanism with `N` joints.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord<const N: usize = LEGS> {
    pub index: u64,
    pub time: f64,
    /// `fixed_from_mobile` as measured, and as it truly was.
    pub measured: Option<Isometry3<f64>>,
    pub truth: Option<Isometry3<f64>>,
    /// Servo error s (eq. 10) from the measurement, and the true one.
    pub s: Option<Vector6<f64>>,
    pub s_true: Option<Vector6<f64>>,
    pub lambda: f64,
    /// The commanded joint velocities (m/s for legs, rad/s for arms).
    pub q_dot: [f64; N],
    pub saturation: f64,
    pub condition: f64,
    /// True joint values (leg lengths, arm angles), and what the
    /// controller's model gives at the measured pose.
    pub leg_lengths_true: Option<[f64; N]>,
    pub leg_lengths_model: Option<[f64; N]>,
    /// The controller's status; None on the final rest frame, where no controller ran.
    pub status: Option<Status>,
    pub vision_failure: Option<String>,
    pub reprojection_rms_px: Option<f64>,
    /// Covariance of `measured`'s fixed-frame error (δt, δθ), where the sensor gives one.
    pub measured_covariance: Option<Matrix6<f64>>,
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

/// Why a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Within the tolerances (the run stops there when asked to).
    Converged,
    /// The timeout passed first.
    Timeout,
    /// Neither error norm made progress over `window_s` seconds: friction
    /// has stopped the legs short of the tolerances.
    Stalled { window_s: f64 },
    /// Timed out with the pattern lost for the last `frames` frames.
    PoseLost { frames: usize, reason: String },
    /// The controller's safety stop (legs at rest until reset).
    SafetyStop(StopReason),
    /// The rig failed or stopped the legs by itself (a camera that stalled,
    /// a lost connection, a rig's watchdog): its message.
    Error(String),
}

impl Outcome {
    /// The machine name of `stopped_because` in `--json` summaries.
    pub fn as_str(&self) -> &'static str {
        match self {
            Outcome::Converged => "converged",
            Outcome::Timeout => "timeout",
            Outcome::Stalled { .. } => "stalled",
            Outcome::PoseLost { .. } => "pose_lost",
            Outcome::SafetyStop(r) => r.as_str(),
            Outcome::Error(_) => "error",
        }
    }

    /// The full message, where there is more to say than the name.
    pub fn detail(&self) -> Option<String> {
        match self {
            Outcome::Converged | Outcome::Timeout => None,
            Outcome::Stalled { window_s } => Some(format!("no progress of the measured error in the last {window_s} s")),
            Outcome::PoseLost { frames, reason } => Some(format!("no pose in the last {frames} frames, legs stopped: {reason}")),
            Outcome::SafetyStop(r) => Some(r.to_string()),
            Outcome::Error(e) => Some(e.clone()),
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The outcome of a run: its frames and its summary.
#[derive(Debug, Clone)]
pub struct ServoRun<const N: usize = LEGS> {
    pub records: Vec<FrameRecord<N>>,
    /// The frame taken after the legs came to rest.
    pub final_frame: Option<FrameRecord<N>>,
    /// Whether the last controlled frame was within the tolerances.
    pub converged: bool,
    /// Why the run ended.
    pub outcome: Outcome,
    /// What went wrong while bringing the legs to rest after the end, if anything.
    pub rest_error: Option<String>,
    /// Frames the controller ran.
    pub iterations: usize,
    pub simulated_s: f64,
    pub wall_s: f64,
}

impl<const N: usize> ServoRun<N> {
    fn first_with<T>(&self, f: impl Fn(&FrameRecord<N>) -> Option<T>) -> Option<T> {
        self.records.iter().find_map(&f)
    }

    fn last_with<T>(&self, f: impl Fn(&FrameRecord<N>) -> Option<T>) -> Option<T> {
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

    /// `stopped_because` of the `--json` summaries.
    pub fn stopped_because(&self) -> &'static str {
        self.outcome.as_str()
    }

    /// The outcome's message, then any trouble bringing the legs to rest.
    pub fn detail(&self) -> Option<String> {
        match (self.outcome.detail(), &self.rest_error) {
            (Some(d), Some(r)) => Some(format!("{d}; {r}")),
            (d, None) => d,
            (None, Some(r)) => Some(r.clone()),
        }
    }
}

/// Runs the loop until convergence, a safety stop, the timeout or an error
/// of the rig. An error does not lose the frames: it ends the run with
/// [`Outcome::Error`] and its message. `on_frame` sees every record with
/// its camera frame as it is made (progress, live logs), the final rest
/// frame included. The same loop drives any mechanism the controller has
/// a [`ServoModel`] of: six legs, a Delta's three arms.
pub fn run_servo<R, P, M, const N: usize>(
    rig: &mut R,
    sensor: &mut P,
    controller: &mut Controller<M, N>,
    goal: &Goal,
    config: &LoopConfig,
    mut on_frame: impl FnMut(&FrameRecord<N>, &CameraFrame<N>),
) -> ServoRun<N>
where
    R: CameraSource<N> + LegActuators<N> + ?Sized,
    P: PoseSensor<N> + ?Sized,
    M: ServoModel<N>,
{
    let wall = Instant::now();
    let mut run = ServoRun {
        records: Vec::new(),
        final_frame: None,
        converged: false,
        outcome: Outcome::Timeout,
        rest_error: None,
        iterations: 0,
        simulated_s: 0.0,
        wall_s: 0.0,
    };
    let mut t0 = None;
    loop {
        let frame = match rig.capture() {
            Ok(f) => f,
            Err(e) => {
                run.outcome = Outcome::Error(e.to_string());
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
                    run.outcome = Outcome::Converged;
                    break;
                }
            }
            Status::Stopped(reason) => {
                run.outcome = Outcome::SafetyStop(reason);
                break;
            }
            _ => run.converged = false,
        }
        if let Some(w) = config.stall_seconds {
            if !run.converged && stalled(&run.records, w) {
                run.outcome = Outcome::Stalled { window_s: w };
                break;
            }
        }
        if let Err(e) = rig.send(&cmd.q_dot) {
            run.outcome = Outcome::Error(e.to_string());
            break;
        }
    }
    // A run that times out with the pattern lost ends for that reason: say so.
    if run.outcome == Outcome::Timeout {
        if let Some(r) = run.records.last().filter(|r| matches!(r.status, Some(Status::PoseLost { .. }))) {
            let frames = run.records.iter().rev().take_while(|r| r.measured.is_none()).count();
            run.outcome = Outcome::PoseLost { frames, reason: r.vision_failure.clone().unwrap_or_else(|| "no measurement".into()) };
        }
    }
    // Bring the legs to rest and look where the robot ended. After a rig
    // error one stop is still tried (a rig whose camera failed may still
    // take commands); its failure is expected and not reported.
    if matches!(run.outcome, Outcome::Error(_)) {
        let _ = rig.send(&[0.0; N]);
    } else {
        let mut rest_ok = true;
        for _ in 0..config.rest_frames.max(1) {
            if let Err(e) = rig.send(&[0.0; N]) {
                run.rest_error = Some(format!("stopping the legs: {e}"));
                rest_ok = false;
                break;
            }
        }
        if rest_ok {
            if let Ok(frame) = rig.capture() {
                let time = frame.timestamp - t0.unwrap_or(frame.timestamp);
                let (record, _) = frame_step(&frame, time, sensor, None::<&mut Controller<M, N>>, goal, config);
                on_frame(&record, &frame);
                run.final_frame = Some(record);
            }
        }
    }
    run.wall_s = wall.elapsed().as_secs_f64();
    run
}

fn unreachable_command<const N: usize>() -> Command<N> {
    // frame_step always returns a command when given a controller.
    Command::rest(Status::PoseLost { missing: 0 })
}

/// One frame: measure, control (when a controller is given), record.
fn frame_step<P: PoseSensor<N> + ?Sized, M: ServoModel<N>, const N: usize>(
    frame: &CameraFrame<N>,
    time: f64,
    sensor: &mut P,
    controller: Option<&mut Controller<M, N>>,
    goal: &Goal,
    config: &LoopConfig,
) -> (FrameRecord<N>, Option<Command<N>>) {
    let tv = Instant::now();
    let m = sensor.measure(frame);
    let vision_seconds = tv.elapsed().as_secs_f64();
    let observed = m.camera_from_pattern.map(|p| SensorPose::from_camera(config.configuration, &p, m.covariance.as_ref()));
    let measured = observed.map(|o| o.fixed_from_mobile);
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
        q_dot: cmd.map_or([0.0; N], |c| c.q_dot),
        saturation: cmd.map_or(1.0, |c| c.saturation),
        condition: cmd.map_or(f64::NAN, |c| c.condition),
        leg_lengths_true: frame.truth.map(|t| t.leg_lengths),
        leg_lengths_model: cmd.and_then(|c| c.model_leg_lengths),
        status: cmd.map(|c| c.status),
        vision_failure: m.failure,
        reprojection_rms_px: m.reprojection_rms_px,
        measured_covariance: observed.and_then(|o| o.covariance),
        dots: m.dots,
        vision_seconds,
        control_seconds,
    };
    (record, cmd)
}

/// The record's status name; `rest` for the frame after the run.
pub fn status_name<const N: usize>(r: &FrameRecord<N>) -> &'static str {
    r.status.as_ref().map_or("rest", Status::as_str)
}
