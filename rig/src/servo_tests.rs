//! The loop on the simulated rig with a simulated pose sensor (no GPU): the
//! paper's Table 1 task, friction, latency, lost poses, calibration error.

use crate::*;
use jointfree_control::Controller;
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::LEGS;
use jointfree_scene::{Configuration, Scenario};
use jointfree_control::{ControllerConfig, Gain, Status, StopReason};
use jointfree_kinematics::robot::perturbed_geometry;
use jointfree_kinematics::GoughStewart;

fn scenario() -> Scenario {
    Scenario::default_scenario()
}

struct Case {
    gain: Gain,
    ideal: bool,
    noise: (f64, f64),
    model: Option<GoughStewart>,
    /// Leg-limit stop on (with the model's own leg lengths).
    limits: bool,
    stall: Option<f64>,
}

impl Case {
    fn new(gain: Gain, ideal: bool) -> Self {
        Self { gain, ideal, noise: (0.0, 0.0), model: None, limits: true, stall: None }
    }
}

fn servo(s: &Scenario, case: &Case) -> ServoRun {
    let (goal, start) = s.servo_poses();
    let actuators = if case.ideal { ActuatorModel::ideal() } else { s.actuators };
    let mut rig = SimulatedRig::new(s, actuators, start, None).expect("rig");
    let mut sensor = NoisyTruthSensor::new(case.noise.0, case.noise.1, s.camera.configuration, 9);
    let config = ControllerConfig {
        gain: case.gain,
        max_leg_speed: s.servo.max_leg_speed,
        limits: case.limits.then(|| s.nominal_limits().into()),
        ..ControllerConfig::default()
    };
    let model = case.model.clone().unwrap_or_else(|| s.nominal_model());
    let mut ctl = Controller::new(model, goal, config).expect("controller");
    let lc = LoopConfig { configuration: s.camera.configuration, period: rig.period(), timeout: s.servo.timeout, stop_when_converged: true, rest_frames: 3, stall_seconds: case.stall };
    let g = Goal { fixed_from_goal: goal, true_fixed_from_goal: Some(goal) };
    run_servo(&mut rig, &mut sensor, &mut ctl, &g, &lc, |_, _| {})
}

fn row(label: &str, r: &ServoRun) -> String {
    let f = |e: Option<ErrorNorms>| e.map_or("-".to_string(), |e| format!("{:9.4} mm {:8.4} mrad", e.translation * 1e3, e.rotation * 1e3));
    format!(
        "{label:<28} initial {} | final measured {} | final true {} | {} after {:.2} s",
        f(r.initial_true()),
        f(r.final_measured()),
        f(r.final_true()),
        r.stopped_because(),
        r.simulated_s
    )
}

fn gains() -> [(&'static str, Gain); 3] {
    [("λ = 3", Gain::Constant(3.0)), ("λ = 8", Gain::Constant(8.0)), ("adaptive", Gain::paper_adaptive())]
}

/// Mutation: two frames of command latency in the rig for one (sim.rs
/// `CommandDelay::new(2)`) leaves λ = 8 moving 2.19e-6 m after converging
/// (bound 2e-6): fails.
#[test]
fn table1_with_ideal_actuators_reaches_the_goal() {
    let s = scenario();
    for (name, gain) in gains() {
        let r = servo(&s, &Case::new(gain, true));
        println!("{}", row(&format!("{name}, ideal, CAD model"), &r));
        let i = r.initial_true().expect("truth");
        assert!((i.translation - 0.0942).abs() < 1e-4 && (i.rotation - 0.312).abs() < 1e-3, "initial {i:?}");
        assert!(r.converged, "{name}: {}", r.stopped_because());
        let f = r.final_true().expect("truth");
        assert!(f.translation <= 0.05e-3 && f.rotation <= 0.2e-3, "{name}: final true {f:?}");
        // Converged means at rest: from the last controlled frame to the
        // frame after the rest commands the platform moves by less than
        // the tolerance's tenth (the last commands act one frame late).
        let last = r.records.last().and_then(|x| x.truth).expect("truth");
        let rest = r.final_frame.as_ref().and_then(|x| x.truth).expect("truth");
        let (dt, dr) = jointfree_kinematics::se3::pose_distance(&last, &rest);
        assert!(dt < 2e-6 && dr < 1e-5, "{name}: moved {dt:e} m, {dr:e} rad after converging");
    }
}

/// Mutation: the rig building its robot with ideal actuators whatever it
/// is given (sim.rs) converges λ = 3 instead of stalling: fails. (Stall on
/// either part (`||` for `&&` in servo.rs `stalled`) gives the same figures: passes.)
#[test]
fn friction_leaves_a_residual_that_the_higher_and_adaptive_gains_reduce() {
    // The paper's Figs. 8-10: with the scenario's dead band (0.2 mm/s),
    // backlash and lag, λ = 3 stalls where |q̇| drops below the dead band;
    // λ = 8 and the adaptive gain (8 near the goal) stall 8/3 closer.
    let s = scenario();
    let mut finals = Vec::new();
    for (name, gain) in gains() {
        let r = servo(&s, &Case { stall: Some(1.0), ..Case::new(gain, false) });
        println!("{}", row(&format!("{name}, friction+backlash"), &r));
        // The legs stop short of the tolerances and the loop says so.
        assert_eq!(r.outcome, Outcome::Stalled { window_s: 1.0 }, "{name}: {:?}", r.detail());
        assert!(r.simulated_s < s.servo.timeout);
        finals.push(r.final_true().expect("truth"));
    }
    let (l3, l8, ad) = (finals[0], finals[1], finals[2]);
    assert!(l8.translation < 0.7 * l3.translation, "λ = 8 {l8:?} vs λ = 3 {l3:?}");
    assert!(ad.translation < 0.7 * l3.translation, "adaptive {ad:?} vs λ = 3 {l3:?}");
    // And friction makes λ = 3 visibly worse than its ideal-actuator run.
    assert!(l3.translation > 0.05e-3, "λ = 3 with friction {l3:?}");
}

/// Mutation: two frames of latency (sim.rs `CommandDelay::new(2)`) leaves
/// leg 0 where it was after the second command: fails.
#[test]
fn commands_act_one_frame_late() {
    let s = scenario();
    let (_, start) = s.servo_poses();
    let mut rig = SimulatedRig::new(&s, ActuatorModel::ideal(), start, None).expect("rig");
    let q0 = rig.robot().leg_lengths();
    let v = [0.01, -0.01, 0.005, 0.0, 0.002, -0.004];
    rig.send(&v).expect("motion");
    assert_eq!(rig.robot().leg_lengths(), q0, "the first command must not act in its own period");
    rig.send(&[0.0; LEGS]).expect("motion");
    let q1 = rig.robot().leg_lengths();
    for i in 0..LEGS {
        assert!((q1[i] - q0[i] - v[i] * rig.period()).abs() < 1e-12, "leg {i}");
    }
    let f = rig.capture().expect("frame");
    assert!((f.timestamp - 2.0 * rig.period()).abs() < 1e-12);
    assert_eq!(f.truth.map(|t| t.leg_lengths), Some(q1));
    assert!(f.image.is_none());
}

/// Drops the frames whose index is in `drop`.
struct Dropout<P> {
    inner: P,
    drop: Vec<std::ops::Range<u64>>,
}

impl<P: PoseSensor> PoseSensor for Dropout<P> {
    fn measure(&mut self, frame: &CameraFrame) -> Measurement {
        if self.drop.iter().any(|r| r.contains(&frame.index)) {
            return Measurement::failed("dropped");
        }
        self.inner.measure(frame)
    }
}

/// Mutation: the controller's `missing > max_missing_frames` for `>=`
/// (control) still holds at frame 102 (`Holding { missing: 3 }`): fails.
#[test]
fn lost_poses_hold_then_stop_the_legs_and_the_loop_recovers() {
    let s = scenario();
    let (goal, start) = s.servo_poses();
    let mut rig = SimulatedRig::new(&s, ActuatorModel::ideal(), start, None).expect("rig");
    let inner = NoisyTruthSensor::new(0.0, 0.0, s.camera.configuration, 1);
    let mut sensor = Dropout { inner, drop: vec![20..22, 100..110] };
    let config = ControllerConfig { max_leg_speed: s.servo.max_leg_speed, max_missing_frames: 3, ..Default::default() };
    let mut ctl = Controller::new(s.nominal_model(), goal, config).expect("controller");
    let lc = LoopConfig { configuration: s.camera.configuration, period: rig.period(), timeout: s.servo.timeout, stop_when_converged: true, rest_frames: 3, stall_seconds: None };
    let g = Goal { fixed_from_goal: goal, true_fixed_from_goal: Some(goal) };
    let r = run_servo(&mut rig, &mut sensor, &mut ctl, &g, &lc, |_, _| {});
    let status = |k: usize| r.records[k].status.expect("a controller ran");
    assert_eq!(status(20), Status::Holding { missing: 1 });
    assert_eq!(r.records[20].q_dot, r.records[19].q_dot);
    assert_eq!(status(101), Status::Holding { missing: 2 });
    for k in 102..110 {
        assert!(matches!(status(k), Status::PoseLost { .. }), "frame {k}: {:?}", status(k));
        assert_eq!(r.records[k].q_dot, [0.0; LEGS]);
    }
    // Frame 103 was commanded zero at 102; the legs are still from 104 on.
    let q = |k: usize| r.records[k].leg_lengths_true.expect("truth");
    assert_eq!(q(104), q(109));
    assert_eq!(status(110), Status::Servoing);
    assert!(r.converged, "{}", r.stopped_because());
    println!("{}", row("λ = 3 with 13 lost frames", &r));
}

/// Mutation: the controller's margin added to the upper limit (control)
/// stops with the model's leg 2 at 0.400296 m (bound 0.3995): fails since the
/// model-leg bound was added (measured 0.399275); the true-limit margin
/// alone passed it, the robot's own stops keep it positive.
#[test]
fn a_goal_past_the_joint_limits_stops_at_the_limit() {
    let s = scenario();
    let (_, start) = s.servo_poses();
    // 12 cm above the home pose: legs longer than their 0.40 m stops.
    let far = s.fixed_from_mobile(&(s.robot.home.isometry() * jointfree_kinematics::se3::pose_from_vectors([0.0, 0.0, 0.12].into(), [0.0; 3].into())));
    let mut rig = SimulatedRig::new(&s, ActuatorModel::ideal(), start, None).expect("rig");
    let mut sensor = NoisyTruthSensor::new(0.0, 0.0, s.camera.configuration, 1);
    let config = ControllerConfig { max_leg_speed: s.servo.max_leg_speed, limits: Some(s.nominal_limits().into()), ..Default::default() };
    let mut ctl = Controller::new(s.nominal_model(), far, config).expect("controller");
    let lc = LoopConfig { configuration: s.camera.configuration, period: rig.period(), timeout: s.servo.timeout, stop_when_converged: true, rest_frames: 3, stall_seconds: None };
    let g = Goal { fixed_from_goal: far, true_fixed_from_goal: Some(far) };
    let r = run_servo(&mut rig, &mut sensor, &mut ctl, &g, &lc, |_, _| {});
    assert!(matches!(r.outcome, Outcome::SafetyStop(StopReason::LegLimit { .. })), "{:?}", r.detail());
    assert!(matches!(r.records.last().and_then(|x| x.status), Some(Status::Stopped(StopReason::LegLimit { .. }))));
    let lim = s.true_limits();
    let q = r.final_frame.as_ref().and_then(|f| f.leg_lengths_true).expect("truth");
    println!("stopped: {} with legs {q:?}", r.detail().unwrap_or_default());
    assert!(lim.margin(&q) > 0.0, "a leg passed its true limit: {q:?}");
    // The robot's own stops alone keep the true margin positive: what the
    // controller promises is its model's legs outside the limit margin.
    let qm = r.records.last().and_then(|x| x.leg_lengths_model).expect("model lengths");
    let (nominal, margin) = (s.nominal_limits(), ControllerConfig::<LEGS>::default().limit_margin);
    println!("model legs at the stop {qm:?}");
    assert!((0..LEGS).all(|i| qm[i] > nominal.min[i] + margin && qm[i] < nominal.max[i] - margin), "model legs within the margin: {qm:?}");
}

/// Mutation: D_inv at the goal instead of the measured pose (control)
/// converges 3 of 3 at 60 mm (the figure says 1): fails. (Dropping the
/// `−[t]× W⁻¹` block leaves every count as it is: passes.)
#[test]
fn calibration_error_sweep() {
    // How far may A_i and B_i be off while the loop still converges? Each
    // point of the nominal model is moved by a Gaussian of σ per axis.
    let s = scenario();
    let truth = s.true_model();
    // The README's figure: every seed converges up to 50 mm, not at 60 mm
    // (1 of 3) nor 80 mm (0 of 3). The seeds are fixed, so this is the
    // figure itself, not a draw: a change of the law that moves it must
    // change the README too.
    let mut all_ok = Vec::new();
    for sigma in [0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08] {
        let mut results = Vec::new();
        for seed in 0..3u64 {
            let model = perturbed_geometry(&truth, sigma, 100 + seed);
            // Limit stops off: they judge leg lengths by the (wrong) model,
            // and here the question is whether the control law converges.
            let r = servo(&s, &Case { model: Some(model), limits: false, ..Case::new(Gain::Constant(3.0), true) });
            results.push(r);
        }
        let ok = results.iter().filter(|r| r.converged).count();
        let times: Vec<String> = results
            .iter()
            .map(|r| {
                let f = r.final_true().expect("truth");
                format!("{} {:.2} s, {:.3} mm {:.3} mrad", r.stopped_because(), r.simulated_s, f.translation * 1e3, f.rotation * 1e3)
            })
            .collect();
        println!("σ = {:5.1} mm per axis: {ok}/3 converged ({})", sigma * 1e3, times.join(", "));
        if ok == 3 {
            for r in &results {
                let f = r.final_true().expect("truth");
                assert!(f.translation <= 0.05e-3 && f.rotation <= 0.2e-3, "σ = {sigma}: converged to {f:?}");
            }
            all_ok.push(sigma);
        }
        if sigma == 0.06 {
            assert_eq!(ok, 1, "σ = 60 mm: {times:?}");
        }
    }
    jointfree_figures::figure!("accuracy.servo.calibration_error", all_ok.last().copied().unwrap_or(0.0) * 1e3)
        .what("robustness to calibration error: largest σ per axis of A_i, B_i at which 3 of 3 seeds converge")
        .unit("mm")
        .digits(0)
        .at_least(0.05e3, "fixed seeds: the figure itself")
        .at_most(0.05e3, "fixed seeds: the figure itself")
        .note("1 of 3 at 60 mm, 0 of 3 at 80 mm")
        .record();
    assert_eq!(all_ok, vec![0.005, 0.01, 0.02, 0.03, 0.04, 0.05], "σ at which all 3 seeds converge");
}

/// Mutation: the simulated sensor reporting `fixed_from_mobile` as
/// `camera_from_pattern` whatever the configuration (sensor.rs) fails the
/// 1e-14 inversion.
#[test]
fn eye_in_hand_measurements_are_inverted_back() {
    let s = scenario();
    let (_, start) = s.servo_poses();
    let mut rig = SimulatedRig::new(&s, ActuatorModel::ideal(), start, None).expect("rig");
    let frame = rig.capture().expect("frame");
    let mut eih = NoisyTruthSensor::new(0.0, 0.0, Configuration::EyeInHand, 1);
    let m = eih.measure(&frame).camera_from_pattern.expect("pose");
    // The camera sees the inverse; the loop turns it back into fixed_from_mobile (eq. 17).
    let back = Configuration::EyeInHand.fixed_from_mobile(&m);
    let (dt, dr) = jointfree_kinematics::se3::pose_distance(&back, &start);
    assert!(dt < 1e-14 && dr < 1e-14);
    let (dt, _) = jointfree_kinematics::se3::pose_distance(&m, &start);
    assert!(dt > 0.1, "the eye-in-hand measurement must be the inverse pose");
}

/// Mutation: the first rotation axis drawn with the translation σ (`i <= 3`,
/// sensor.rs) gives a rotation RMS of 2.50e-5 for 3e-5 (bound 6 %): fails.
#[test]
fn noisy_sensor_has_the_requested_noise() {
    let s = scenario();
    let (_, start) = s.servo_poses();
    let mut rig = SimulatedRig::new(&s, ActuatorModel::ideal(), start, None).expect("rig");
    let frame = rig.capture().expect("frame");
    let mut sensor = NoisyTruthSensor::new(1e-5, 3e-5, s.camera.configuration, 4);
    let n = 2000;
    let (mut st, mut sr) = (0.0, 0.0);
    for _ in 0..n {
        let m = sensor.measure(&frame).camera_from_pattern.expect("pose");
        let d = jointfree_kinematics::se3::log_pose(&(start.inverse() * m));
        st += d.fixed_rows::<3>(0).norm_squared();
        sr += d.fixed_rows::<3>(3).norm_squared();
    }
    let (st, sr) = ((st / (3.0 * n as f64)).sqrt(), (sr / (3.0 * n as f64)).sqrt());
    // 6000 samples per part: the RMS is within a few percent of σ.
    assert!((st / 1e-5 - 1.0).abs() < 0.06 && (sr / 3e-5 - 1.0).abs() < 0.06, "{st:e} {sr:e}");
}

/// Mutation: the observation adapter not inverting the eye-in-hand pose
/// (observation.rs) times out at 135.5 mm true error: fails.
#[test]
fn the_same_loop_servos_eye_in_hand() {
    // Camera on the platform looking down at a pattern on the base (eq. 17):
    // fixed = pattern, mobile = camera, and the measurement is inverted.
    let mut s = scenario();
    s.camera.configuration = Configuration::EyeInHand;
    s.camera.mount = jointfree_scene::scenario::PoseSpec { translation: [0.0, 0.0, -0.02], rotation: [std::f64::consts::PI, 0.0, 0.0] };
    s.pattern.mount = jointfree_scene::scenario::PoseSpec { translation: [0.0, 0.0, 0.0], rotation: [0.0, 0.0, 0.0] };
    // Table 1's error seen from the camera would take legs past their stops: a smaller one.
    s.servo.initial_error = jointfree_scene::scenario::PoseSpec { translation: [0.03, 0.01, -0.01], rotation: [0.02, 0.0, 0.1] };
    let (goal, start) = s.servo_poses();
    // The pose the sensor reports really is the camera's view of the pattern.
    assert!(s.camera_from_pattern(&start).translation.vector.z > 0.2);
    let r = servo(&s, &Case::new(Gain::Constant(3.0), true));
    println!("{}", row("eye-in-hand, λ = 3, ideal", &r));
    assert!(r.converged, "{} {:?}", r.stopped_because(), r.detail());
    let f = r.final_true().expect("truth");
    assert!(f.translation <= 0.05e-3 && f.rotation <= 0.2e-3, "{f:?}");
    let (dt, dr) = jointfree_kinematics::se3::pose_distance(&r.final_frame.as_ref().and_then(|x| x.truth).expect("truth"), &goal);
    assert!(dt < 0.05e-3 && dr < 0.2e-3);
}
