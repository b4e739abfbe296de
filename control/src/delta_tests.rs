//! The same controller on a Delta robot (issue #18): three revolute arms,
//! a nacelle that only translates, so the task is the translation of `s`.
//! Closed loop on [`SimulatedDelta`] with the true pose (or the true pose
//! plus vision-like noise) as feedback.

use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::se3::{exp_twist, pose_from_vectors};
use jointfree_kinematics::{ArmLimits, Delta, DeltaDesign, SimulatedDelta, DELTA_LEGS};
use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::closed_loop_tests::log_slope;
use crate::*;

fn design() -> DeltaDesign {
    DeltaDesign { base_radius: 0.2, nacelle_radius: 0.05, arm: 0.25, forearm: 0.6 }
}

/// Eye-to-hand, as the kinematics crate's tests: the camera 1.4 m from
/// the base and turned, the pattern frame offset and tilted on the nacelle.
fn frames() -> (Isometry3<f64>, Isometry3<f64>) {
    let fixed_from_base = pose_from_vectors(Vector3::new(0.05, -0.1, 1.4), Vector3::new(2.8, 0.3, -0.2));
    let mobile_from_nacelle = pose_from_vectors(Vector3::new(0.01, 0.02, -0.03), Vector3::new(0.1, -0.2, 0.4));
    (fixed_from_base, mobile_from_nacelle)
}

/// The CAD Delta in the sensor frames, its home pose (every arm at 0.5
/// rad) and the arms' stops.
fn cad() -> (Delta, Isometry3<f64>, ArmLimits) {
    let (fixed_from_base, mobile_from_nacelle) = frames();
    let delta = Delta::from_design(&design(), &fixed_from_base, &mobile_from_nacelle).expect("valid design");
    let home = fixed_from_base * design().home(0.5).expect("reachable") * mobile_from_nacelle.inverse();
    (delta, home, ArmLimits::uniform(-0.3, 1.2))
}

/// A built Delta: the CAD one with manufacturing errors of `sigma` metres
/// on A_i, B_i, l_i, L_i and `sigma / 0.25` rad on each arm's plane.
fn manufactured(cad: &Delta, sigma: f64, seed: u64) -> Delta {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut n = || rng.sample::<f64, _>(StandardNormal);
    let mut d = cad.clone();
    for i in 0..DELTA_LEGS {
        d.a[i] += Vector3::new(n(), n(), n()) * sigma;
        d.b[i] += Vector3::new(n(), n(), n()) * sigma;
        d.arm[i] += n() * sigma;
        d.forearm[i] += n() * sigma;
        let tilt = UnitQuaternion::from_scaled_axis(Vector3::new(n(), n(), n()) * (sigma / 0.25));
        d.x[i] = tilt * d.x[i];
        d.y[i] = tilt * d.y[i];
    }
    d.validate().expect("still a Delta");
    d
}

/// Drives of the size of the hexapod scenario's (lag 20 ms, dead band
/// 0.2 mm/s, backlash 20 µm) seen at the end of a 0.25 m arm.
fn realistic_drives() -> ActuatorModel {
    ActuatorModel { time_constant: 0.02, friction_speed: 8e-4, backlash: 8e-5, max_speed: 2.0, limit_repeatability: 4e-5 }
}

struct Run {
    times: Vec<f64>,
    errors: Vec<Vector6<f64>>,
    poses: Vec<Isometry3<f64>>,
    commands: Vec<Command<DELTA_LEGS>>,
}

/// Closed loop: `period` per frame, one frame of latency (the command
/// computed from this frame's pose acts during the next), the pose plus
/// `noise` = (translation, rotation) 1σ per axis.
#[allow(clippy::too_many_arguments)]
fn run(model: &Delta, truth: &Delta, drives: ActuatorModel, goal: Isometry3<f64>, start: Isometry3<f64>, config: ControllerConfig<DELTA_LEGS>, period: f64, duration: f64, noise: (f64, f64), seed: u64) -> Run {
    let (_, _, limits) = cad();
    let mut robot = SimulatedDelta::new(truth.clone(), limits, drives, start, period.min(1e-3), seed).expect("robot");
    let mut ctl = Controller::new(model.clone(), goal, config).expect("controller");
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut out = Run { times: vec![], errors: vec![], poses: vec![], commands: vec![] };
    let mut pending = [0.0; DELTA_LEGS];
    let n = (duration / period).round() as usize;
    for k in 0..n {
        let pose = robot.pose();
        let mut g = || rng.sample::<f64, _>(StandardNormal);
        let e = Vector6::new(g() * noise.0, g() * noise.0, g() * noise.0, g() * noise.1, g() * noise.1, g() * noise.1);
        let measured = Isometry3::from_parts((pose.translation.vector + e.fixed_rows::<3>(0)).into(), UnitQuaternion::from_scaled_axis(e.fixed_rows::<3>(3).into_owned()) * pose.rotation);
        let cmd = ctl.step(Some(&measured), period);
        out.times.push(k as f64 * period);
        out.errors.push(servo_error(&pose, &goal));
        out.poses.push(pose);
        out.commands.push(cmd);
        robot.apply(&pending, period).expect("inside the workspace");
        pending = cmd.q_dot;
        if cmd.status.is_at_rest() && pending == [0.0; DELTA_LEGS] && k > 0 {
            // One more frame so the last command has acted.
            out.poses.push(robot.pose());
            out.errors.push(servo_error(&robot.pose(), &goal));
            break;
        }
    }
    out
}

/// A start 40 mm from the goal, off every axis; the goal's orientation
/// turned 0.1 rad from the nacelle's, which the Delta cannot follow.
fn start_and_goal(home: &Isometry3<f64>) -> (Isometry3<f64>, Isometry3<f64>) {
    let start = home * exp_twist(&Vector6::new(0.025, -0.02, 0.024, 0.0, 0.0, 0.0));
    let turned = UnitQuaternion::from_scaled_axis(Vector3::new(0.06, -0.05, 0.06));
    let goal = Isometry3::from_parts(home.translation, turned * home.rotation);
    (start, goal)
}

/// With the true model and ideal drives, ‖ᵐt_m*‖ decays at rate λ (the
/// zero-order hold's −ln(1 − λT)/T), while the rotation part of `s` stays
/// what it was (the nacelle cannot turn; no rotation is commanded).
/// Mutation: the full law `pbvs_twist` for the Delta (`Task::Full` in its
/// `ServoModel`): the rotation part asks for an ω that D_inv's rotation
/// columns turn into arm motion, which only moves the nacelle: rate 2.21
/// against 3.01 at λ = 3, fails (and the loop below ends 7 mm off).
#[test]
fn the_translation_decays_at_rate_lambda_and_the_rotation_is_left_alone() {
    let (delta, home, _) = cad();
    let (start, goal) = start_and_goal(&home);
    for lambda in [3.0, 8.0] {
        let period = 1e-3;
        let config = ControllerConfig { gain: Gain::Constant(lambda), max_leg_speed: 1e3, tolerance_translation: 1e-12, ..ControllerConfig::default() };
        let r = run(&delta, &delta, ActuatorModel::ideal(), goal, start, config, period, 1.0, (0.0, 0.0), 1);
        // Skip the latency's first frame.
        let t: Vec<f64> = r.errors[1..].iter().map(|s| translation_part(s).norm()).collect();
        let rate = -log_slope(&r.times[1..t.len() + 1], &t);
        // One frame of latency and a zero-order hold: the error obeys
        // e_{k+1} = e_k − λT e_{k−1}, whose dominant root z gives −ln z / T.
        let a = lambda * period;
        let z = (1.0 + (1.0 - 4.0 * a).sqrt()) / 2.0;
        let expected = -z.ln() / period;
        println!("Delta, λ = {lambda}: fitted rate {rate:.5}, expected {expected:.5}");
        jointfree_figures::figure!(format!("accuracy.control.delta.decay_rate.{lambda}"), rate)
            .what(format!("Delta robot, translation task: fitted decay rate of ‖ᵐt_m*‖ at λ = {lambda} (period 1 ms, one frame of latency)"))
            .unit("1/s")
            .digits(4)
            .at_least(expected * (1.0 - 2e-3), format!("{expected:.4} expected with the latency and a zero-order hold, within 0.2 %"))
            .at_most(expected * (1.0 + 2e-3), format!("{expected:.4} expected with the latency and a zero-order hold, within 0.2 %"))
            .check();
        let theta0 = rotation_part(&r.errors[0]);
        let drift = r.errors.iter().map(|s| (rotation_part(s) - theta0).norm()).fold(0.0, f64::max);
        assert!(drift < 1e-12, "the rotation error moved by {drift:e} rad");
        let turn: f64 = Vector3::new(0.06, -0.05, 0.06).norm();
        assert!((theta0.norm() - turn).abs() < 1e-9, "the goal's orientation is {turn} rad off: {}", theta0.norm());
        assert!(r.commands.iter().all(|c| rotation_part(&c.twist) == Vector3::zeros()), "a rotation was commanded");
    }
}

/// The CAD model driving a built Delta (0.3 mm, 1.2 mrad of manufacturing
/// errors), the drives of the hexapod's scenario at the arm's scale, the
/// paper's adaptive gain, the pose measured with vision-like noise (3 µm,
/// 30 µrad per axis): after 8 s the true error is ≤ 0.05 mm (the issue's
/// goal) at each of 8 seeds. The model's error only bends the path: the
/// loop closes on the measured pose. What is left is the dead band's: near
/// the goal the commands fall below the friction speed and the arms stop
/// (measured 41-42 µm; the hexapod's legs stall the same way), so the
/// controller does not declare convergence at its 20 µm tolerance.
/// Mutation: the gain's λ computed from the whole ‖s‖ (rotation included,
/// the full task's choice) keeps it near its far value 0.8, where the
/// dead band stalls the loop at 0.6 mm: fails.
#[test]
fn a_built_delta_reaches_its_goal_under_the_adaptive_gain() {
    let (cad_model, home, _) = cad();
    let (start, goal) = start_and_goal(&home);
    let mut worst: f64 = 0.0;
    for seed in 0..8 {
        let truth = manufactured(&cad_model, 3e-4, seed);
        let config = ControllerConfig { gain: Gain::paper_adaptive(), max_leg_speed: 0.5, ..ControllerConfig::default() };
        let r = run(&cad_model, &truth, realistic_drives(), goal, start, config, 0.01, 8.0, (3e-6, 3e-5), seed);
        let final_error = translation_part(r.errors.last().expect("frames")).norm();
        let reached = r.errors.iter().position(|s| translation_part(s).norm() < 5e-5).map(|k| k as f64 * 0.01);
        worst = worst.max(final_error);
        println!("seed {seed}: within 0.05 mm from {reached:?} s, true error after 8 s {:.1} µm ({:?})", final_error * 1e6, r.commands.last().map(|c| c.status));
    }
    jointfree_figures::figure!("accuracy.control.delta.final_error", worst * 1e3)
        .what("Delta robot, CAD model on 8 built robots, drives at the arm's scale, adaptive gain, pose noise 3 µm / 30 µrad: worst true error after 8 s")
        .unit("mm")
        .digits(4)
        .at_most(0.05, "the issue's goal")
        .note("the dead band stalls the arms near the goal")
        .check();
}

/// A goal past an arm's stop stops the loop before it gets there, naming
/// the arm in radians. Mutation: the limit check skipped (`limits: None`):
/// the loop turns the arms past that angle to the goal (`Converged`),
/// fails at the stop.
#[test]
fn a_goal_past_an_arm_stop_is_refused_in_radians() {
    let (delta, home, _) = cad();
    let q_home = delta.joint_angles(&home).expect("reachable");
    // 12 cm down along the base's axis: every arm turns further down.
    let lower = Isometry3::from_parts((home.translation.vector + (frames().0.rotation * Vector3::new(0.0, 0.0, -0.12))).into(), home.rotation);
    let q_lower = delta.joint_angles(&lower).expect("reachable");
    assert!((0..DELTA_LEGS).all(|i| q_lower[i] > q_home[i]), "{q_lower:?} against {q_home:?}");
    let stop = q_home[0] + 0.5 * (q_lower[0] - q_home[0]);
    let limits = JointLimits { min: [-0.3; DELTA_LEGS], max: [stop; DELTA_LEGS] };
    let config = ControllerConfig { gain: Gain::Constant(3.0), max_leg_speed: 0.5, limits: Some(limits), ..ControllerConfig::default() };
    let r = run(&delta, &delta, ActuatorModel::ideal(), lower, home, config, 0.01, 5.0, (0.0, 0.0), 2);
    let last = r.commands.last().expect("frames");
    let Status::Stopped(reason @ StopReason::LegLimit { predicted, limit, unit, .. }) = last.status else {
        panic!("expected an arm-limit stop, got {:?}", last.status);
    };
    assert_eq!((limit, unit), (stop, "rad"));
    assert!(predicted > stop - 5e-4, "predicted {predicted}");
    let q = delta.joint_angles(r.poses.last().expect("frames")).expect("reachable");
    assert!(q.iter().all(|&v| v < stop), "{q:?} against the stop {stop}");
    assert!(reason.to_string().contains(" rad, past its limit "), "{reason}");
}

/// A pose out of the Delta's reach (an arm cannot meet its forearm) is a
/// safety stop, not a NaN command.
#[test]
fn an_unreachable_pose_stops_the_loop() {
    let (delta, home, _) = cad();
    let mut ctl = Controller::new(delta.clone(), home, ControllerConfig::default()).expect("controller");
    let far = Isometry3::from_parts((home.translation.vector + Vector3::new(0.0, 0.0, 2.0)).into(), home.rotation);
    assert!(delta.joint_angles(&far).is_err());
    let c = ctl.step(Some(&far), 0.01);
    assert!(matches!(c.status, Status::Stopped(StopReason::IllConditioned { .. })), "{:?}", c.status);
    assert_eq!(c.q_dot, [0.0; DELTA_LEGS]);
}
