//! `jointfree servo --scenario delta`: the same loop on a Delta robot. The
//! simulated Delta is rendered, vision measures the pattern on its nacelle,
//! the controller (its `Delta` [`jointfree_control::ServoModel`]: a
//! translation-only task, three arm velocities) drives it. What differs
//! from the hexapod is only the model, the rig and the joints' units.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use jointfree_control::{Controller, ControllerConfig, Gain};
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::{ArmLimits, Delta, Isometry3, Vector3, DELTA_LEGS};
use jointfree_render::Renderer;
use jointfree_rig::{ErrorNorms, Goal, PoseSensor, SimulatedDeltaRig};
use jointfree_scene::dataset::Dataset;
use jointfree_scene::delta::{DeltaCalibrationFile, DeltaScenario};
use jointfree_scene::{GrayImage, Mechanism};
use serde_json::json;

use super::servo::{mcap_frame, print_table, summary_json, Args};

/// The Delta's arms A_i → C_i and forearms C_i → B_i where they truly are,
/// in the camera frame (eye-to-hand: the fixed frame), as the MCAP log's
/// six leg segments.
fn delta_segments(truth: &Delta, fixed_from_mobile: &Isometry3<f64>, q: &[f64; DELTA_LEGS]) -> [[nalgebra::Point3<f64>; 2]; 6] {
    std::array::from_fn(|k| {
        let i = k % DELTA_LEGS;
        let elbow = nalgebra::Point3::from(truth.elbow(i, q[i]));
        if k < DELTA_LEGS {
            [nalgebra::Point3::from(truth.a[i]), elbow]
        } else {
            [elbow, fixed_from_mobile * nalgebra::Point3::from(truth.b[i])]
        }
    })
}

pub fn run(args: Args, s: DeltaScenario) -> Result<()> {
    // What the Delta's path does not have (yet), refused by name rather than ignored.
    let refuse = |flag: &str, why: &str| Err(anyhow!("{flag}: {why} (scenario {:?} is a Delta robot's)", s.name));
    if args.bench.is_some() {
        return refuse("--bench", "the loop benchmark runs the hexapod");
    }
    if args.rig.is_some() {
        return refuse("--rig", "the rig protocol carries six leg velocities");
    }
    if args.watch.monitor || !args.watch.inject_drift.is_empty() {
        return refuse("--monitor / --inject-drift", "the model monitor watches a hexapod's legs");
    }
    let gain: Gain = args.gain.parse().map_err(|e| anyhow!("--gain: {e}"))?;
    let conf = s.camera.configuration;
    let (truth, true_limits) = s.truth().map_err(|e| anyhow!("scenario {:?}: {e}", s.name))?;
    let (model, limits, source): (Delta, ArmLimits, String) = match &args.calib {
        None => {
            tracing::warn!("no --calib given: D_inv uses the scenario's nominal (CAD) Delta, not a calibrated one");
            (s.nominal_model(), s.nominal_limits(), "nominal (CAD)".into())
        }
        Some(path) => {
            let c = DeltaCalibrationFile::load(path).with_context(|| format!("reading the Delta calibration {}", path.display()))?;
            if c.configuration != conf {
                bail!("{}: calibration is {} but the scenario is {}", path.display(), c.configuration.as_str(), conf.as_str());
            }
            let (m, l) = c.model().with_context(|| format!("{}: the calibrated Delta", path.display()))?;
            (m, l, format!("calibrated ({}, {})", c.method, path.display()))
        }
    };
    let actuators = if args.ideal { ActuatorModel::ideal() } else { s.actuators };
    let (scenario_goal, start) = s.servo_poses();
    let use_vision = args.use_vision()?;
    let renderer = if use_vision {
        let r = Renderer::new(&s.camera_model()).map_err(|e| anyhow!("no GPU adapter for rendering the camera images: {e}"))?;
        tracing::info!("rendering on {}", r.adapter_name());
        Some(r)
    } else {
        None
    };
    let (goal, goal_source) = if let Some(text) = &args.goal_pose {
        let v: [f64; 6] = super::servo::parse_numbers(text, "--goal-pose")?;
        let g = conf.fixed_from_mobile(&pose_from_vectors(Vector3::new(v[0], v[1], v[2]), Vector3::new(v[3], v[4], v[5])));
        (Goal { fixed_from_goal: g, true_fixed_from_goal: Some(g) }, "pose".to_string())
    } else if let Some(path) = &args.goal_image {
        let image = GrayImage::load_png(path).with_context(|| format!("reading the goal image {}", path.display()))?;
        let params = jointfree_vision::VisionParams::default();
        let found = jointfree_vision::locate_pattern(&image, &s.camera_model(), &s.pattern(), &params).with_context(|| format!("no pattern pose in the goal image {}", path.display()))?;
        let g = conf.fixed_from_mobile(&found.camera_from_pattern);
        (Goal { fixed_from_goal: g, true_fixed_from_goal: None }, format!("image {}", path.display()))
    } else {
        (Goal { fixed_from_goal: scenario_goal, true_fixed_from_goal: Some(scenario_goal) }, "scenario".to_string())
    };
    // The goal's position must be one the model can reach inside its stops.
    match model.joint_angles(&goal.fixed_from_goal) {
        Ok(q) if limits.check(&q).is_ok() => {}
        Ok(q) => bail!("the goal puts the arms at {q:?} rad, outside the model's stops"),
        Err(e) => bail!("the goal is out of the Delta's reach: {e}"),
    }
    let config = ControllerConfig::<DELTA_LEGS> {
        gain,
        max_leg_speed: s.servo.max_leg_speed,
        limits: (!args.tuning.no_limit_stop).then_some(limits.into()),
        limit_margin: 2e-3,
        max_condition: args.tuning.max_condition,
        max_missing_frames: args.tuning.max_missing_frames,
        tolerance_translation: args.tuning.tol_translation,
        tolerance_rotation: args.tuning.tol_rotation,
        ..ControllerConfig::default()
    };
    let mut controller = Controller::new(model.clone(), goal.fixed_from_goal, config).map_err(|e| anyhow!("{e}"))?;
    let mut rig = SimulatedDeltaRig::new(&s, actuators, start, renderer)?;
    if args.full_scene {
        if !use_vision {
            bail!("--full-scene renders images for vision: it needs --sensor vision");
        }
        rig = rig.with_full_scene()?;
    }
    let loop_config = args.loop_config(conf, rig.period(), s.servo.timeout)?;
    let (mut vision, mut truth_sensor) = args.sensors(s.camera_model(), s.pattern(), conf, s.image.seed)?;
    let sensor: &mut dyn PoseSensor<DELTA_LEGS> = if use_vision { &mut vision } else { &mut truth_sensor };
    tracing::info!("servoing the Delta with λ = {gain}, {} actuators, model {source}, goal from {goal_source}", if args.ideal { "ideal" } else { "the scenario's" });
    let mcap = match (&args.mcap, &args.live) {
        (None, None) => None,
        (path, live) => {
            let description: Dataset<DELTA_LEGS> =
                Dataset { root: PathBuf::from("."), mechanism: Mechanism::Delta, configuration: conf, camera: s.camera_model(), pattern: s.pattern(), images: Vec::new() };
            let text = description.to_toml_string().map_err(|e| anyhow!("{e}"))?;
            let live = live.as_ref().map(|l| l.as_deref().unwrap_or(super::servo::DEFAULT_LIVE));
            Some(crate::mcap_log::RunLog::open(path.as_deref(), live, &s.camera_model(), &text)?)
        }
    };
    let mut mcap_error: Option<anyhow::Error> = None;
    let run = jointfree_rig::run_servo(&mut rig, sensor, &mut controller, &goal, &loop_config, |r, frame| {
        if r.index % 50 == 0 {
            if let Some(sv) = r.s {
                let e = ErrorNorms::of(&sv);
                tracing::debug!("t = {:.2} s: ‖t‖ = {:.3e} m, θ = {:.3e} rad, λ = {:.2}, {}", r.time, e.translation, e.rotation, r.lambda, jointfree_rig::status_name(r));
            }
        }
        if let (Some(log), None) = (&mcap, &mcap_error) {
            let segments = match (r.truth, r.leg_lengths_true) {
                (Some(p), Some(q)) if conf == jointfree_scene::Configuration::EyeToHand => Some(delta_segments(&truth, &p, &q)),
                _ => None,
            };
            if let Err(e) = log.log_frame(&mcap_frame(r, frame, conf, segments, (&true_limits.min, &true_limits.max))) {
                tracing::warn!("MCAP log and live view stopped: {e:#}");
                mcap_error = Some(e);
            }
        }
    });
    super::servo::finish_logs(mcap, args.log.as_deref(), &run)?;
    if let Some(dir) = &args.plots {
        let goal_q = goal.true_fixed_from_goal.and_then(|g| truth.joint_angles(&g).ok());
        let title = format!("Delta, λ = {gain}, {} actuators", if args.ideal { "ideal" } else { "scenario" });
        let files = crate::plots::write_servo_plots(&run, dir, &title, goal_q, (&true_limits.min, &true_limits.max), crate::plots::Joints::DELTA_ARMS)?;
        tracing::info!("plots: {}", files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    let mut summary = summary_json(&run, &gain, &source, &goal_source, args.ideal, use_vision, conf);
    summary["mechanism"] = json!("delta");
    summary["task"] = json!("translation");
    if use_vision {
        summary["vision_mode"] = json!(args.tuning.vision);
        summary["vision_redetections"] = json!(vision.redetections);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_table(&run, &gain);
    }
    if let jointfree_rig::Outcome::Error(e) = &run.outcome {
        bail!("servo run failed: {e}");
    }
    Ok(())
}
