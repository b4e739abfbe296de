//! `jointfree servo`: pose-based visual servoing of the simulated robot,
//! from rendered pixels through vision and the PBVS law to leg velocities.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use jointfree_control::{Controller, ControllerConfig, Gain};
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::{Isometry3, LegLimits, Vector3, LEGS};
use jointfree_render::Renderer;
use jointfree_scene::dataset::{Calibration, Dataset};
use jointfree_scene::{Configuration, GrayImage, Scenario};
use serde_json::json;

use crate::mcap_log::{Frame as McapFrame, RunLog, ServoState};
use jointfree_rig::{CameraFrame, ErrorNorms, FrameRecord, Goal, LoopConfig, NoisyTruthSensor, Outcome, PatternSearch, PoseSensor, RemoteRig, RigIo, ServoRun, SimulatedRig, VisionSensor};

/// Arguments of `jointfree servo`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Examples:
  jointfree servo --gain 3                         the paper's Table 1 task, nominal (CAD) model
  jointfree servo --calib calib.toml --gain adaptive --plots plots/
  jointfree servo --ideal --gain 8 --json          ideal actuators (no lag, friction, backlash)
  jointfree servo --goal-image goal.png            teach by showing: servo to the pose seen in goal.png
  jointfree servo --sensor truth --pose-noise 1e-5,5e-5   no renderer: true pose plus noise")]
pub struct Args {
    /// Scenario file, or a built-in name (`default`, `dense`, `sharp`, or
    /// `delta`: a Delta robot, servoed in translation).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Calibration (calib.toml) whose A_i, B_i (a Delta's arms) feed D_inv;
    /// without it the scenario's nominal (CAD) model is used.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Control gain: a number, `adaptive` (0.8 + 7.2 e^(-200‖s‖)), or
    /// `adaptive(AT_ZERO,FAR,RATE)`.
    #[arg(long, default_value = "3")]
    pub gain: String,
    /// Ideal actuators: no lag, friction or backlash (the scenario's otherwise).
    #[arg(long)]
    pub ideal: bool,
    /// Goal pose camera_from_pattern as `tx,ty,tz,rx,ry,rz` (m, rotation
    /// vector in rad; what `jointfree detect` prints). Default: the scenario's goal.
    #[arg(long, conflicts_with = "goal_image", allow_hyphen_values = true)]
    pub goal_pose: Option<String>,
    /// Goal image (PNG): the goal is the pose vision measures in it.
    #[arg(long)]
    pub goal_image: Option<PathBuf>,
    /// Pose sensor: `vision` (render and track, the default) or `truth`
    /// (the true pose plus --pose-noise, no renderer).
    #[arg(long, default_value = "vision")]
    pub sensor: String,
    /// With --sensor truth: 1-sigma noise `translation,rotation` per axis (m, rad).
    #[arg(long, default_value = "0,0")]
    pub pose_noise: String,
    /// Write PNG plots here: translation and rotation errors (linear and
    /// log10), joint errors and leg lengths against their limits.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// Write the per-frame log as CSV.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Write the run as an MCAP file for Foxglove: images, detected dots,
    /// estimated and true poses, legs, and the servo state of every frame.
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// Serve the run live to Foxglove over its WebSocket protocol, with the
    /// MCAP log's topics (default address 127.0.0.1:8765; in Foxglove: Open
    /// connection → Foxglove WebSocket → ws://HOST:PORT).
    #[arg(long, value_name = "ADDR", num_args = 0..=1)]
    pub live: Option<Option<String>>,
    /// Safety and convergence settings.
    #[command(flatten)]
    pub tuning: Box<Tuning>,
    /// The model monitor and fault injection.
    #[command(flatten)]
    pub watch: Box<super::monitor::MonitorArgs>,
    /// Render the whole robot (base, legs, platform), not only the pattern:
    /// legs then hide dots as they pass in front of them.
    #[arg(long)]
    pub full_scene: bool,
    /// Print the JSON summary of formats.md on stdout.
    #[arg(long)]
    pub json: bool,
    /// Instead of servoing: time N closed-loop iterations (pattern-only
    /// render, vision tracking, control, simulated robot) and report loop_hz.
    #[arg(long, value_name = "N")]
    pub bench: Option<usize>,
    /// Drive a rig in another process over the rig protocol (`jointfree
    /// rig-sim --listen ADDR`, or a real rig's driver) instead of the
    /// simulator in this one: HOST:PORT. The rig renders and moves; this
    /// process runs vision and control.
    #[arg(long, value_name = "ADDR", conflicts_with_all = ["full_scene", "ideal"])]
    pub rig: Option<String>,
}

/// The loop's safety, convergence and vision settings (boxed: they make the
/// subcommand's arguments large).
#[derive(Debug, clap::Args)]
pub struct Tuning {
    /// Simulated seconds before giving up (default: the scenario's servo.timeout).
    #[arg(long)]
    pub timeout: Option<f64>,
    /// Converged when the mean measured ‖ᵐt_m*‖ over the last 10 frames is
    /// below this, m (and each frame below 4 times it) ...
    #[arg(long, default_value_t = 2e-5)]
    pub tol_translation: f64,
    /// ... and the same for θ, rad.
    #[arg(long, default_value_t = 1e-4)]
    pub tol_rotation: f64,
    /// No joint-limit stop (it judges leg lengths by the model, so a coarse
    /// model trips it early); the robot's hard stops still hold.
    #[arg(long)]
    pub no_limit_stop: bool,
    /// Stop the motion where D_inv's condition number passes this.
    #[arg(long, default_value_t = 200.0)]
    pub max_condition: f64,
    /// How vision finds the pattern: `track` (vision's tracker, detection
    /// when a fit looks off) or `detect` (from scratch in every frame).
    #[arg(long, default_value = "track")]
    pub vision: String,
    /// Reject a vision pose whose reprojection RMS passes this, px (the
    /// frame then counts as one without a pose).
    #[arg(long, default_value_t = VisionSensor::DEFAULT_MAX_REPROJECTION_PX)]
    pub max_reprojection_px: f64,
    /// Frames without a pose before the legs are stopped.
    #[arg(long, default_value_t = 3)]
    pub max_missing_frames: usize,
    /// End the run as `stalled` after this many simulated seconds without
    /// progress (friction stops the legs short of the goal); 0: never.
    #[arg(long, default_value_t = 1.0)]
    pub stall_after: f64,
}

/// Where `--live` serves when given no address (Foxglove's default port).
pub(crate) const DEFAULT_LIVE: &str = "127.0.0.1:8765";

/// The kinematic model the controller uses, and where it came from.
struct ModelChoice {
    model: jointfree_kinematics::GoughStewart,
    limits: LegLimits,
    source: String,
    /// The calibration's 1σ on A_i and B_i, where it gives them all.
    sigmas: Option<super::monitor::LegSigmas>,
}

fn choose_model(args: &Args, scenario: &Scenario) -> Result<ModelChoice> {
    match &args.calib {
        None => {
            tracing::warn!("no --calib given: D_inv uses the scenario's nominal (CAD) model, not a calibrated one");
            Ok(ModelChoice { model: scenario.nominal_model(), limits: scenario.nominal_limits(), source: "nominal (CAD)".into(), sigmas: None })
        }
        Some(path) => {
            let c = Calibration::load(path).with_context(|| format!("reading the calibration {}", path.display()))?;
            if c.configuration != scenario.camera.configuration {
                bail!(
                    "{}: calibration is {} but the scenario is {}",
                    path.display(),
                    c.configuration.as_str(),
                    scenario.camera.configuration.as_str()
                );
            }
            // Joint limits from the calibration where it gives them all, else nominal.
            let mut limits = scenario.nominal_limits();
            if c.legs.iter().all(|l| l.q_min.is_some() && l.q_max.is_some()) {
                for (i, l) in c.legs.iter().enumerate().take(LEGS) {
                    limits.min[i] = l.q_min.unwrap_or(limits.min[i]);
                    limits.max[i] = l.q_max.unwrap_or(limits.max[i]);
                }
            }
            let sigmas = c.legs.iter().all(|l| l.sigma_a.is_some() && l.sigma_b.is_some()).then(|| {
                (std::array::from_fn(|i| c.legs[i].sigma_a.unwrap_or_default()), std::array::from_fn(|i| c.legs[i].sigma_b.unwrap_or_default()))
            });
            Ok(ModelChoice { model: c.model(), limits, source: format!("calibrated ({}, {})", c.method, path.display()), sigmas })
        }
    }
}

pub(crate) fn parse_numbers<const N: usize>(text: &str, what: &str) -> Result<[f64; N]> {
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("{what} {text:?}: {e}"))?;
    if v.len() != N || v.iter().any(|x| !x.is_finite()) {
        bail!("{what} {text:?}: expected {N} finite comma-separated numbers");
    }
    Ok(std::array::from_fn(|i| v[i]))
}

impl Args {
    /// `--sensor`: whether vision measures the pose (else the truth plus `--pose-noise`).
    pub(crate) fn use_vision(&self) -> Result<bool> {
        match self.sensor.as_str() {
            "vision" => Ok(true),
            "truth" => Ok(false),
            other => bail!("--sensor {other:?}: expected `vision` or `truth`"),
        }
    }

    /// The loop's settings from the tuning, at the camera's `period`;
    /// `default_timeout` is the scenario's.
    pub(crate) fn loop_config(&self, configuration: Configuration, period: f64, default_timeout: f64) -> Result<LoopConfig> {
        let config = LoopConfig {
            configuration,
            period,
            timeout: self.tuning.timeout.unwrap_or(default_timeout),
            stop_when_converged: true,
            rest_frames: 3,
            stall_seconds: Some(self.tuning.stall_after).filter(|&w| w > 0.0),
        };
        if !(config.timeout.is_finite() && config.timeout > 0.0) {
            bail!("--timeout must be finite and > 0, got {}", config.timeout);
        }
        Ok(config)
    }

    /// Both pose sensors: vision on `camera` and `pattern` with `--vision`
    /// and its gate, and the truth plus `--pose-noise` (seeded with `seed`).
    pub(crate) fn sensors(&self, camera: jointfree_scene::Camera, pattern: jointfree_scene::Pattern, configuration: Configuration, seed: u64) -> Result<(VisionSensor, NoisyTruthSensor)> {
        let mut vision = VisionSensor::for_camera(camera, pattern);
        vision.max_reprojection_px = self.tuning.max_reprojection_px;
        vision.mode = match self.tuning.vision.as_str() {
            "track" => PatternSearch::Track,
            "detect" => PatternSearch::Detect,
            other => bail!("--vision {other:?}: expected `track` or `detect`"),
        };
        let [st, sr]: [f64; 2] = parse_numbers(&self.pose_noise, "--pose-noise")?;
        if st < 0.0 || sr < 0.0 {
            bail!("--pose-noise must be >= 0, got {}", self.pose_noise);
        }
        Ok((vision, NoisyTruthSensor::new(st, sr, configuration, seed)))
    }
}

/// Closes the MCAP log and live view, and writes `--log`'s CSV.
pub(crate) fn finish_logs<const N: usize>(mcap: Option<RunLog>, csv: Option<&std::path::Path>, run: &ServoRun<N>) -> Result<()> {
    if let Some(log) = mcap {
        let path = log.path().map(|p| p.to_path_buf());
        log.finish()?;
        if let Some(path) = path {
            tracing::info!("MCAP log written to {}", path.display());
        }
    }
    if let Some(path) = csv {
        crate::servo_log::write_csv(run, path)?;
        tracing::info!("per-frame log written to {}", path.display());
    }
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let scenario = match super::load_any_scenario(args.scenario.as_deref())? {
        jointfree_scene::AnyScenario::GoughStewart(s) => s,
        jointfree_scene::AnyScenario::Delta(s) => return super::servo_delta::run(args, s),
    };
    if let Some(frames) = args.bench {
        let b = crate::loop_bench::bench_loop(&scenario, frames.max(2), false)?;
        let full = if scenario.camera.configuration == Configuration::EyeToHand {
            Some(crate::loop_bench::bench_loop(&scenario, frames.max(2), true)?)
        } else {
            None
        };
        let v = json!({
            "loop_hz": b.loop_hz,
            "loop_frames": b.frames,
            "loop_render_ms": b.render_ms,
            "loop_vision_ms": b.vision_ms,
            "loop_control_us": b.control_us,
            "loop_other_ms": b.other_ms,
            "loop_full_scene_hz": full.map(|f| f.loop_hz),
            "loop_full_scene_render_ms": full.map(|f| f.render_ms),
        });
        if args.json {
            println!("{}", serde_json::to_string_pretty(&v)?);
        } else {
            for (name, b) in [("pattern only", Some(b)), ("full scene", full)] {
                let Some(b) = b else { continue };
                println!(
                    "closed loop, {name}: {:.1} Hz over {} frames (render {:.3} ms, vision {:.3} ms, control {:.1} µs, robot and rest {:.3} ms per frame)",
                    b.loop_hz, b.frames, b.render_ms, b.vision_ms, b.control_us, b.other_ms
                );
            }
        }
        return Ok(());
    }
    let gain: Gain = args.gain.parse().map_err(|e| anyhow!("--gain: {e}"))?;
    let choice = choose_model(&args, &scenario)?;
    let actuators = if args.ideal { ActuatorModel::ideal() } else { scenario.actuators };
    let conf = scenario.camera.configuration;
    let (scenario_goal, start) = scenario.servo_poses();

    let use_vision = args.use_vision()?;
    let renderer = if use_vision && args.rig.is_none() {
        let r = Renderer::new(&scenario.camera_model()).map_err(|e| anyhow!("no GPU adapter for rendering the camera images: {e}"))?;
        tracing::info!("rendering on {}", r.adapter_name());
        Some(r)
    } else {
        None
    };

    let (goal, goal_source) = if let Some(text) = &args.goal_pose {
        let v: [f64; 6] = parse_numbers(text, "--goal-pose")?;
        let camera_from_pattern = pose_from_vectors(Vector3::new(v[0], v[1], v[2]), Vector3::new(v[3], v[4], v[5]));
        let g = conf.fixed_from_mobile(&camera_from_pattern);
        (Goal { fixed_from_goal: g, true_fixed_from_goal: Some(g) }, "pose".to_string())
    } else if let Some(path) = &args.goal_image {
        let image = GrayImage::load_png(path).with_context(|| format!("reading the goal image {}", path.display()))?;
        let camera_from_pattern = VisionSensor::locate(&scenario, &image).with_context(|| format!("no pattern pose in the goal image {}", path.display()))?;
        let g = conf.fixed_from_mobile(&camera_from_pattern);
        // The true pose the goal image was taken at is unknown here.
        (Goal { fixed_from_goal: g, true_fixed_from_goal: None }, format!("image {}", path.display()))
    } else {
        (Goal { fixed_from_goal: scenario_goal, true_fixed_from_goal: Some(scenario_goal) }, "scenario".to_string())
    };

    let config = ControllerConfig {
        gain,
        max_leg_speed: scenario.servo.max_leg_speed,
        limits: (!args.tuning.no_limit_stop).then_some(choice.limits.into()),
        max_condition: args.tuning.max_condition,
        max_missing_frames: args.tuning.max_missing_frames,
        tolerance_translation: args.tuning.tol_translation,
        tolerance_rotation: args.tuning.tol_rotation,
        ..ControllerConfig::default()
    };
    let mut controller = Controller::new(choice.model.clone(), goal.fixed_from_goal, config).map_err(|e| anyhow!("{e}"))?;
    let (mut rig, period): (Box<dyn RigIo>, f64) = match &args.rig {
        Some(addr) => {
            if !args.watch.inject_drift.is_empty() {
                bail!("--inject-drift shifts a joint of the simulated robot: it cannot be used with --rig");
            }
            let remote = RemoteRig::connect(addr, "jointfree servo").with_context(|| format!("connecting to the rig at {addr}"))?;
            let w = remote.welcome().clone();
            tracing::info!("rig `{}` at {addr}: {}x{}, {:.1} fps, watchdog {:.0} ms", w.name, w.width, w.height, 1.0 / w.frame_period_s, w.watchdog_s * 1e3);
            if (w.width, w.height) != (scenario.camera.width, scenario.camera.height) || w.configuration != conf {
                bail!(
                    "the rig at {addr} has a {}x{} {} camera but the scenario's is {}x{} {}",
                    w.width,
                    w.height,
                    w.configuration.as_str(),
                    scenario.camera.width,
                    scenario.camera.height,
                    conf.as_str()
                );
            }
            (Box::new(remote), w.frame_period_s)
        }
        None => {
            let mut sim = SimulatedRig::new(&scenario, actuators, start, renderer)?;
            for text in &args.watch.inject_drift {
                sim.schedule_drift(super::monitor::parse_drift(text)?)?;
            }
            if args.full_scene {
                if !use_vision {
                    bail!("--full-scene renders images for vision: it needs --sensor vision");
                }
                sim = sim.with_full_scene()?;
            }
            let period = sim.period();
            (Box::new(sim), period)
        }
    };
    let loop_config = args.loop_config(conf, period, scenario.servo.timeout)?;
    let (mut vision, mut truth_sensor) = args.sensors(scenario.camera_model(), scenario.pattern(), conf, scenario.image.seed)?;
    let sensor: &mut dyn PoseSensor = if use_vision { &mut vision } else { &mut truth_sensor };
    tracing::info!(
        "servoing with λ = {gain}, {} actuators, model {}, goal from {goal_source}",
        if args.ideal { "ideal" } else { "the scenario's" },
        choice.source
    );
    let mcap = match (&args.mcap, &args.live) {
        (None, None) => None,
        (path, live) => {
            let description: Dataset = Dataset {
                root: PathBuf::from("."),
                mechanism: jointfree_scene::Mechanism::GoughStewart,
                configuration: conf,
                camera: scenario.camera_model(),
                pattern: scenario.pattern(),
                images: Vec::new(),
            };
            let text = description.to_toml_string().map_err(|e| anyhow!("{e}"))?;
            let live = live.as_ref().map(|l| l.as_deref().unwrap_or(DEFAULT_LIVE));
            Some(RunLog::open(path.as_deref(), live, &scenario.camera_model(), &text)?)
        }
    };
    let mut monitor = if args.watch.monitor {
        Some(super::monitor::RunMonitor::new(&args.watch, &choice.model, choice.sigmas, scenario.robot.error_sigma, actuators, period)?)
    } else {
        None
    };
    if let Some(log) = &mcap {
        log.write_metadata("rig", rig_metadata(&actuators, &choice.model, args.rig.is_none().then(|| scenario.true_model()).as_ref(), conf)?)?;
    }
    let mut mcap_error: Option<anyhow::Error> = None;
    let truth_model = scenario.true_model();
    let limits = scenario.true_limits();
    let run = jointfree_rig::run_servo(rig.as_mut(), sensor, &mut controller, &goal, &loop_config, |r, frame| {
        if r.index % 50 == 0 {
            if let Some(s) = r.s {
                let e = ErrorNorms::of(&s);
                tracing::debug!("t = {:.2} s: ‖t‖ = {:.3e} m, θ = {:.3e} rad, λ = {:.2}, {}", r.time, e.translation, e.rotation, r.lambda, jointfree_rig::status_name(r));
            }
        }
        let monitored = monitor.as_mut().and_then(|m| m.observe(r));
        if let (Some(log), None) = (&mcap, &mcap_error) {
            if let Some(legs) = &monitored {
                log.log_monitor(r.time, legs);
            }
            if let Err(e) = log.log_frame(&mcap_frame(r, frame, conf, hexapod_legs(r, conf, &truth_model), (&limits.min, &limits.max))) {
                tracing::warn!("MCAP log and live view stopped: {e:#}");
                mcap_error = Some(e);
            }
        }
    });
    // Write what was produced before judging the run.
    finish_logs(mcap, args.log.as_deref(), &run)?;
    if let Some(dir) = &args.plots {
        let goal_q = goal.true_fixed_from_goal.map(|g| scenario.true_model().leg_lengths(&g));
        let title = format!("λ = {gain}, {} actuators", if args.ideal { "ideal" } else { "scenario" });
        let mut files = crate::plots::write_servo_plots(&run, dir, &title, goal_q, (&limits.min, &limits.max), crate::plots::Joints::LEGS)?;
        if let Some(m) = &monitor {
            files.push(crate::plots::write_monitor_plot(&m.history, m.monitor.alarms(), dir, &title)?);
        }
        tracing::info!("plots: {}", files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }

    let mut summary = summary_json(&run, &gain, &choice.source, &goal_source, args.ideal, use_vision, conf);
    if let Some(m) = &monitor {
        summary["monitor"] = m.summary();
        summary["injected_drifts"] = json!(args.watch.inject_drift);
        for a in m.monitor.alarms() {
            tracing::warn!("monitor: leg {} inconsistent with the model at t = {:.3} s ({} test), estimated joint shift {:.3} mm", a.leg + 1, a.t, a.test.as_str(), a.estimate.shift.norm() * 1e3);
        }
    }
    if use_vision {
        summary["vision_mode"] = json!(args.tuning.vision);
        summary["vision_redetections"] = json!(vision.redetections);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_table(&run, &gain);
    }
    if let Outcome::Error(e) = &run.outcome {
        bail!("servo run failed: {e}");
    }
    Ok(())
}

/// The `rig` metadata of the MCAP log: what `calibrate --method
/// differential` needs besides the frames (the drives' model, the command
/// latency, the controller's model to start from) and, from the simulator,
/// the true model for `--truth`.
fn rig_metadata(actuators: &ActuatorModel, model: &jointfree_kinematics::GoughStewart, truth: Option<&jointfree_kinematics::GoughStewart>, conf: Configuration) -> Result<std::collections::BTreeMap<String, String>> {
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("actuators.toml".to_string(), toml::to_string(actuators).map_err(|e| anyhow!("the actuator model as TOML: {e}"))?);
    meta.insert("latency_frames".to_string(), "1".to_string());
    let as_calib = |m: &jointfree_kinematics::GoughStewart, method: &str| {
        Calibration {
            format: jointfree_scene::dataset::CALIB_FORMAT.to_string(),
            method: method.to_string(),
            configuration: conf,
            residual_unit: None,
            legs: (0..LEGS)
                .map(|i| jointfree_scene::dataset::CalibLeg { a: m.a[i].into(), b: m.b[i].into(), q_min: None, q_max: None, q0: None, sigma_a: None, sigma_b: None, rms_residual: None })
                .collect(),
        }
        .to_toml_string()
        .map_err(|e| anyhow!("{e}"))
    };
    meta.insert("model.toml".to_string(), as_calib(model, "controller model")?);
    if let Some(t) = truth {
        meta.insert("truth.toml".to_string(), as_calib(t, "truth")?);
    }
    Ok(meta)
}

/// The hexapod's legs A_i → B_i where they truly are, in the camera frame.
fn hexapod_legs(r: &FrameRecord, conf: Configuration, truth: &jointfree_kinematics::GoughStewart) -> Option<[[nalgebra::Point3<f64>; 2]; LEGS]> {
    r.truth.map(|fixed_from_mobile| {
        // The camera is the fixed frame eye-to-hand, the mobile one eye-in-hand.
        let camera_from_fixed = match conf {
            Configuration::EyeToHand => Isometry3::identity(),
            Configuration::EyeInHand => fixed_from_mobile.inverse(),
        };
        let camera_from_mobile = camera_from_fixed * fixed_from_mobile;
        std::array::from_fn(|i| [camera_from_fixed * nalgebra::Point3::from(truth.a[i]), camera_from_mobile * nalgebra::Point3::from(truth.b[i])])
    })
}

/// One frame of the MCAP log, for a mechanism of `N` joints with limits
/// `min`, `max`; `legs`: six segments to draw in the camera frame (a
/// hexapod's legs, a Delta's arms and forearms).
pub fn mcap_frame<'a, const N: usize>(
    r: &FrameRecord<N>,
    frame: &'a CameraFrame<N>,
    conf: Configuration,
    legs: Option<[[nalgebra::Point3<f64>; 2]; LEGS]>,
    (min, max): (&[f64; N], &[f64; N]),
) -> McapFrame<'a> {
    let camera_pose = |p: Option<Isometry3<f64>>| p.map(|p| conf.camera_from_pattern(&p));
    let norms = |s: Option<jointfree_kinematics::Vector6<f64>>| s.map(|s| ErrorNorms::of(&s)).unwrap_or(ErrorNorms { translation: 0.0, rotation: 0.0 });
    let (e, et) = (norms(r.s), norms(r.s_true));
    McapFrame {
        time_s: r.time,
        image: frame.image.as_ref(),
        dots: r.dots.clone(),
        estimated: camera_pose(r.measured),
        truth: camera_pose(r.truth),
        legs,
        servo: Some(ServoState {
            time_s: r.time,
            translation_error_m: e.translation,
            rotation_error_rad: e.rotation,
            true_translation_error_m: et.translation,
            true_rotation_error_rad: et.rotation,
            s: r.s.map(|s| s.iter().copied().collect()).unwrap_or_default(),
            lambda: r.lambda,
            q_dot: r.q_dot.to_vec(),
            leg_lengths: r.leg_lengths_true.or(r.leg_lengths_model).map(|q| q.to_vec()).unwrap_or_default(),
            leg_min: min.to_vec(),
            leg_max: max.to_vec(),
            status: jointfree_rig::status_name(r).to_string(),
            measured_pose: r.measured.map(|p| p.translation.vector.iter().chain(p.rotation.scaled_axis().iter()).copied().collect()).unwrap_or_default(),
            pose_covariance: r.measured_covariance.filter(|_| r.measured.is_some()).map(|c| c.transpose().iter().copied().collect()).unwrap_or_default(),
        }),
    }
}

fn norms_json(e: Option<ErrorNorms>) -> serde_json::Value {
    match e {
        Some(e) => json!({"translation_error": e.translation, "rotation_error": e.rotation}),
        None => serde_json::Value::Null,
    }
}

/// camera_from_pattern of a fixed_from_mobile, as translation and rotation vector.
fn pose_json(fixed_from_mobile: Option<Isometry3<f64>>, configuration: Configuration) -> serde_json::Value {
    match fixed_from_mobile {
        Some(p) => {
            // Eq. 16-17 are their own inverse.
            let c = configuration.camera_from_pattern(&p);
            let (t, r) = (c.translation.vector, c.rotation.scaled_axis());
            json!({"translation": [t.x, t.y, t.z], "rotation": [r.x, r.y, r.z]})
        }
        None => serde_json::Value::Null,
    }
}

/// The JSON summary of formats.md, with a few more keys.
pub fn summary_json<const N: usize>(run: &ServoRun<N>, gain: &Gain, model: &str, goal_source: &str, ideal: bool, vision: bool, configuration: Configuration) -> serde_json::Value {
    let without_pose = run.records.iter().filter(|r| r.measured.is_none()).count();
    let peak_saturation = run.records.iter().map(|r| r.saturation).fold(1.0, f64::min);
    json!({
        "gain": gain.to_string(),
        "converged": run.converged,
        "iterations": run.iterations,
        "simulated_s": run.simulated_s,
        "initial": norms_json(run.initial_measured()),
        "initial_true": norms_json(run.initial_true()),
        "final_measured": norms_json(run.final_measured()),
        "final_true": norms_json(run.final_true()),
        "stopped_because": run.stopped_because(),
        "detail": run.detail(),
        "model": model,
        "goal": goal_source,
        "actuators": if ideal { "ideal" } else { "scenario" },
        "sensor": if vision { "vision" } else { "truth" },
        "final_pose_measured": pose_json(run.final_frame.as_ref().and_then(|f| f.measured), configuration),
        "final_pose_true": pose_json(run.final_frame.as_ref().and_then(|f| f.truth), configuration),
        "frames_without_pose": without_pose,
        "min_saturation_factor": peak_saturation,
        "wall_ms": run.wall_s * 1e3,
    })
}

pub fn print_table<const N: usize>(run: &ServoRun<N>, gain: &Gain) {
    let f = |e: Option<ErrorNorms>| match e {
        Some(e) => format!("{:>12.6} mm {:>10.4} mrad", e.translation * 1e3, e.rotation * 1e3),
        None => format!("{:>15} {:>15}", "-", "-"),
    };
    println!("λ = {gain}: {} after {} frames ({:.2} s simulated, {:.2} s wall)", run.stopped_because(), run.iterations, run.simulated_s, run.wall_s);
    if let Some(d) = run.detail() {
        println!("  {d}");
    }
    println!("                     position        orientation");
    println!("initial (measured) {}", f(run.initial_measured()));
    println!("initial (true)     {}", f(run.initial_true()));
    println!("final (measured)   {}", f(run.final_measured()));
    println!("final (true)       {}", f(run.final_true()));
}
