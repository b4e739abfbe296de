//! The controller in closed loop on the kinematic model with perfect pose
//! feedback: decay rate, decoupling, saturation and every safety stop.

use jointfree_kinematics::robot::{perturbed_geometry, ActuatorModel, SimulatedRobot};
use jointfree_kinematics::se3::{exp_twist, pose_from_vectors};
use jointfree_kinematics::{GoughStewart, LegLimits, LEGS};
use nalgebra::{Isometry3, Vector3, Vector6};

use crate::*;

/// The default scenario's hexapod in its base and platform frames (fixed =
/// base, mobile = platform): radii 0.20 / 0.17 m, half angles 0.1 rad.
fn hexapod() -> (GoughStewart, Isometry3<f64>, LegLimits) {
    use std::f64::consts::PI;
    let third = 2.0 * PI / 3.0;
    let side = |i: usize| if i % 2 == 0 { -1.0 } else { 1.0 };
    let a = std::array::from_fn(|i| {
        let ang = (i / 2) as f64 * third + side(i) * 0.1;
        Vector3::new(0.2 * ang.cos(), 0.2 * ang.sin(), 0.0)
    });
    let b = std::array::from_fn(|i| {
        let ang = (i / 2) as f64 * third + side(i) * (third / 2.0 - 0.1);
        Vector3::new(0.17 * ang.cos(), 0.17 * ang.sin(), 0.0)
    });
    let home = pose_from_vectors(Vector3::new(0.0, 0.0, 0.3029), Vector3::zeros());
    (GoughStewart::new(a, b), home, LegLimits::uniform(0.28, 0.40))
}

/// The default scenario's Table 1 error: ‖t‖ = 94.2 mm, θ = 0.312 rad.
fn table1_error() -> Isometry3<f64> {
    pose_from_vectors(Vector3::new(0.09132, 0.00723, 0.02194), Vector3::new(-0.06286, -0.00404, -0.30558))
}

struct Run {
    times: Vec<f64>,
    errors: Vec<Vector6<f64>>,
    poses: Vec<Isometry3<f64>>,
    commands: Vec<Command>,
}

/// Closed loop on a simulated robot with ideal actuators and perfect pose
/// feedback, command refreshed every `period`, no latency.
fn run(model: &GoughStewart, truth: &GoughStewart, goal: Isometry3<f64>, start: Isometry3<f64>, config: ControllerConfig, period: f64, duration: f64) -> Run {
    let limits = LegLimits::uniform(0.2, 0.5);
    let mut robot = SimulatedRobot::new(truth.clone(), limits, ActuatorModel::ideal(), start, period.min(1e-3), 3).expect("robot");
    let mut ctl = Controller::new(model.clone(), goal, config).expect("controller");
    let mut out = Run { times: vec![], errors: vec![], poses: vec![], commands: vec![] };
    let n = (duration / period).round() as usize;
    for k in 0..n {
        let pose = robot.pose();
        let cmd = ctl.step(Some(&pose), period);
        out.times.push(k as f64 * period);
        out.errors.push(servo_error(&pose, &goal));
        out.poses.push(pose);
        out.commands.push(cmd);
        if cmd.status.is_at_rest() {
            break;
        }
        robot.apply(&cmd.q_dot, period).expect("inside the workspace");
    }
    out
}

/// Least-squares slope of ln(y) against t.
pub(crate) fn log_slope(t: &[f64], y: &[f64]) -> f64 {
    let n = t.len() as f64;
    let ly: Vec<f64> = y.iter().map(|v| v.ln()).collect();
    let mt = t.iter().sum::<f64>() / n;
    let ml = ly.iter().sum::<f64>() / n;
    let num: f64 = t.iter().zip(&ly).map(|(a, b)| (a - mt) * (b - ml)).sum();
    let den: f64 = t.iter().map(|a| (a - mt).powi(2)).sum();
    num / den
}

fn unsaturated(gain: Gain) -> ControllerConfig {
    ControllerConfig { gain, max_leg_speed: 1e3, tolerance_translation: 1e-12, tolerance_rotation: 1e-12, ..ControllerConfig::default() }
}

/// Mutation: the error's translation expressed in the fixed frame instead
/// of the mobile one (`mRf`-rotated, interaction.rs `servo_error`) fits a
/// translation rate of 2.963 against 3.0045 at λ = 3 (limit 0.2 %): fails.
/// (Dropping the `−[t]× W⁻¹` coupling does not change ‖t‖'s rate, only its
/// direction: the screw test below catches that one.)
#[test]
fn errors_decay_exponentially_at_rate_lambda() {
    let (gs, home, _) = hexapod();
    let goal = home;
    let start = goal * table1_error().inverse();
    for lambda in [3.0, 8.0] {
        let period = 1e-3;
        let r = run(&gs, &gs, goal, start, unsaturated(Gain::Constant(lambda)), period, 1.0);
        let t: Vec<f64> = r.errors.iter().map(|s| translation_part(s).norm()).collect();
        let th: Vec<f64> = r.errors.iter().map(|s| rotation_part(s).norm()).collect();
        let rate_t = -log_slope(&r.times, &t);
        let rate_r = -log_slope(&r.times, &th);
        // A zero-order hold at period T decays as (1 − λT)^k: rate −ln(1 − λT)/T.
        let expected = -(1.0 - lambda * period).ln() / period;
        println!("λ = {lambda}: fitted rates {rate_t:.5} (translation), {rate_r:.5} (rotation), expected {expected:.5}");
        jointfree_figures::figure!(format!("accuracy.control.decay_rate.{lambda}"), rate_t)
            .what(format!("decoupling: fitted decay rate of the translation error at λ = {lambda} (period 1 ms)"))
            .unit("1/s")
            .digits(4)
            .at_least(expected * (1.0 - 2e-3), format!("{expected:.4} expected with a zero-order hold, within 0.2 %"))
            .at_most(expected * (1.0 + 2e-3), format!("{expected:.4} expected with a zero-order hold, within 0.2 %"))
            .note(format!("rotation {rate_r:.4}"))
            .check();
        assert!((rate_r / expected - 1.0).abs() < 2e-3, "rotation rate {rate_r} vs {expected}");
        // And it is λ itself to within the discretisation, λT/2.
        assert!((rate_t / lambda - 1.0).abs() < lambda * period, "rate {rate_t} vs λ {lambda}");
    }
}

/// Mutation: the interaction inverse without its `−[t]× W⁻¹` coupling
/// block (interaction.rs) drifts the translation direction by 0.278 rad
/// (limit 2e-3): fails.
#[test]
fn translation_and_rotation_are_decoupled_along_a_screw() {
    // ᵐt_m* keeps its direction in m and the rotation keeps its axis: the
    // screw of the paper's Fig. 6. With saturation on, the same path is
    // followed (all legs scaled together), only slower.
    let (gs, home, _) = hexapod();
    let goal = home;
    let start = goal * table1_error().inverse();
    let s0 = error_of(&table1_error());
    let (t0, r0) = (translation_part(&s0).normalize(), rotation_part(&s0).normalize());
    for max_speed in [1e3, 0.05] {
        let config = ControllerConfig { max_leg_speed: max_speed, ..unsaturated(Gain::Constant(3.0)) };
        let r = run(&gs, &gs, goal, start, config, 1e-3, 2.0);
        let mut worst_t: f64 = 0.0;
        let mut worst_r: f64 = 0.0;
        let mut saturated = 0;
        for (s, c) in r.errors.iter().zip(&r.commands) {
            let (t, w) = (translation_part(s), rotation_part(s));
            if t.norm() > 1e-4 {
                worst_t = worst_t.max(t.normalize().cross(&t0).norm());
            }
            if w.norm() > 1e-4 {
                worst_r = worst_r.max(w.normalize().cross(&r0).norm());
            }
            saturated += usize::from(c.saturation < 1.0);
        }
        println!("max leg speed {max_speed}: direction drift {worst_t:.2e} rad (t), {worst_r:.2e} rad (axis), {saturated} saturated frames");
        // First order in the 1 ms hold: the drift stays tiny.
        assert!(worst_t < 2e-3 && worst_r < 2e-3, "drift {worst_t:e}, {worst_r:e}");
        if max_speed < 1.0 {
            assert!(saturated > 100, "the saturated case must saturate ({saturated} frames)");
        }
    }
}

/// Mutation: D_inv evaluated at the goal instead of the measured pose
/// (controller.rs) leaves the line by 2.16e-3 m and turns 7.5e-4 rad
/// (limits 5.4e-6 m, 1e-5 rad): fails.
#[test]
fn pure_translation_follows_a_straight_line() {
    let (gs, home, _) = hexapod();
    let goal = home;
    let m_from_goal = pose_from_vectors(Vector3::new(0.03, -0.04, 0.02), Vector3::zeros());
    let start = goal * m_from_goal.inverse();
    let r = run(&gs, &gs, goal, start, unsaturated(Gain::Constant(3.0)), 1e-3, 2.0);
    let p0 = start.translation.vector;
    let dir = (goal.translation.vector - p0).normalize();
    let mut off: f64 = 0.0;
    let mut turn: f64 = 0.0;
    for p in &r.poses {
        let d = p.translation.vector - p0;
        off = off.max((d - dir * d.dot(&dir)).norm());
        turn = turn.max((start.rotation.inverse() * p.rotation).angle());
    }
    let travel = (goal.translation.vector - p0).norm();
    println!("off the {travel:.4} m line by {off:.2e} m, turned by {turn:.2e} rad");
    // Leg velocities are held for 1 ms while D_inv changes: the path leaves
    // the line at first order in the hold only, far below a curved path's.
    assert!(off < 1e-4 * travel && turn < 1e-5, "off {off:e} m, turn {turn:e} rad");
}

/// Mutation: the settle test's translation mean taken on the whole 6-vector
/// (`mean.norm() < tt`, controller.rs `is_settled`) converges late, at 4.62 s
/// against 4.21 s, where the frame before would already have passed: fails.
#[test]
fn converges_and_then_rests() {
    let (gs, home, _) = hexapod();
    let start = home * table1_error().inverse();
    let config = ControllerConfig { max_leg_speed: 0.05, tolerance_translation: 1e-6, tolerance_rotation: 1e-5, ..Default::default() };
    let r = run(&gs, &gs, home, start, config, 0.01, 10.0);
    let last = r.commands.last().expect("frames");
    assert_eq!(last.status, Status::Converged);
    assert_eq!(last.q_dot, [0.0; LEGS]);
    let s = r.errors.last().copied().expect("frames");
    println!("converged after {:.2} s at {:.2e} m, {:.2e} rad", r.times.last().copied().unwrap_or(0.0), translation_part(&s).norm(), rotation_part(&s).norm());
    assert!(translation_part(&s).norm() < 1e-6 && rotation_part(&s).norm() < 1e-5);
    // Over the ten-frame window: the mean within the tolerances, each frame within 4x.
    let n = r.errors.len();
    let window = &r.errors[n - 10..];
    let mean = window.iter().sum::<Vector6<f64>>() / 10.0;
    assert!(translation_part(&mean).norm() < 1e-6 && rotation_part(&mean).norm() < 1e-5);
    assert!(window.iter().all(|s| translation_part(s).norm() < 4e-6 && rotation_part(s).norm() < 4e-5));
    // One frame earlier the test would not have passed.
    let before = &r.errors[n - 11..n - 1];
    let mean = before.iter().sum::<Vector6<f64>>() / 10.0;
    let all = before.iter().all(|s| translation_part(s).norm() < 4e-6 && rotation_part(s).norm() < 4e-5);
    assert!(!(all && translation_part(&mean).norm() < 1e-6 && rotation_part(&mean).norm() < 1e-5));
}

/// Mutation: each leg clamped to the speed limit on its own instead of the
/// command scaled as a whole (controller.rs) turns q̇ by cos 0.893 (limit
/// 1 − 1e-14): fails.
#[test]
fn saturation_scales_all_legs_together() {
    let (gs, home, _) = hexapod();
    let start = home * table1_error().inverse();
    let mut free = Controller::new(gs.clone(), home, unsaturated(Gain::Constant(8.0))).expect("ok");
    let config = ControllerConfig { gain: Gain::Constant(8.0), max_leg_speed: 0.02, ..Default::default() };
    let mut sat = Controller::new(gs, home, config).expect("ok");
    let a = free.step(Some(&start), 0.01);
    let b = sat.step(Some(&start), 0.01);
    let na = a.q_dot.iter().map(|v| v * v).sum::<f64>().sqrt();
    let nb = b.q_dot.iter().map(|v| v * v).sum::<f64>().sqrt();
    let cos = a.q_dot.iter().zip(&b.q_dot).map(|(x, y)| x * y).sum::<f64>() / (na * nb);
    let peak = b.q_dot.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    println!("unsaturated peak {:.4} m/s, saturated peak {peak:.4} m/s, cos {cos}", a.q_dot.iter().fold(0.0f64, |m, v| m.max(v.abs())));
    assert!((peak - 0.02).abs() < 1e-15);
    assert!(cos > 1.0 - 1e-14, "direction changed: cos {cos}");
    assert!((b.saturation - nb / na).abs() < 1e-12);
    // The twist is scaled by the same factor.
    assert!((b.twist - a.twist * b.saturation).norm() < 1e-14);
}

/// Mutation: the margin added to the upper limit instead of taken off
/// (controller.rs) stops with predicted 0.400539 m and legs at 0.399539 m
/// (bounds 0.4000 and 0.3995): fails, since the two bounds were tightened
/// from `predicted > 0.3995` and `q < 0.40` alone, which it passed.
#[test]
fn a_command_towards_a_joint_limit_stops_the_motion() {
    let (gs, home, limits) = hexapod();
    // A goal 0.15 m up needs legs longer than the 0.40 m stops.
    let goal = home * pose_from_vectors(Vector3::new(0.0, 0.0, 0.15), Vector3::zeros());
    assert!(gs.leg_lengths(&goal).iter().any(|&q| q > 0.40));
    let config = ControllerConfig { limits: Some(limits.into()), max_leg_speed: 0.05, ..Default::default() };
    let r = run(&gs, &gs, goal, home, config, 0.01, 10.0);
    let last = r.commands.last().expect("frames");
    let Status::Stopped(StopReason::LegLimit { leg, predicted, limit, unit }) = last.status else {
        panic!("expected a leg-limit stop, got {:?}", last.status);
    };
    assert_eq!((limit, unit), (0.40, "m"));
    // The stop comes in the frame where the prediction crosses limit −
    // margin: past it by at most one frame's travel at the speed limit.
    assert!(predicted > 0.40 - 5e-4 && predicted <= 0.40 - 5e-4 + 0.05 * 0.01, "predicted {predicted}");
    assert_eq!(last.q_dot, [0.0; LEGS]);
    // No leg came within the margin of its limit, and the stopped leg is the longest one.
    let q = gs.leg_lengths(r.poses.last().expect("frames"));
    let longest = (0..LEGS).max_by(|&i, &j| q[i].total_cmp(&q[j])).unwrap_or(0);
    assert!(q.iter().all(|&v| v < 0.40 - 5e-4), "{q:?}");
    assert!((q[leg] - q[longest]).abs() < 1e-9, "leg {leg} stopped, leg {longest} longest: {q:?}");
    println!("stopped: {} (legs {q:?})", StopReason::LegLimit { leg, predicted, limit, unit });
    // Latched until reset.
    let mut ctl = Controller::new(gs.clone(), goal, ControllerConfig { limits: Some(limits.into()), ..Default::default() }).expect("ok");
    let pose = *r.poses.last().expect("frames");
    let first = ctl.step(Some(&pose), 0.01);
    assert!(matches!(first.status, Status::Stopped(StopReason::LegLimit { .. })));
    ctl.set_goal(home).expect("finite");
    assert!(matches!(ctl.step(Some(&pose), 0.01).status, Status::Stopped(_)));
    ctl.reset();
    assert_eq!(ctl.step(Some(&pose), 0.01).status, Status::Servoing);
}

/// Mutation: D_inv evaluated at the goal instead of the measured pose
/// (controller.rs) stops at home already (condition 14.49 > 12.01): fails.
#[test]
fn an_ill_conditioned_pose_stops_the_motion() {
    let (gs, home, _) = hexapod();
    let cond = gs.condition_number(&home);
    let goal = home * table1_error();
    let mut ctl = Controller::new(gs.clone(), goal, ControllerConfig { max_condition: cond * 1.01, ..Default::default() }).expect("ok");
    assert_eq!(ctl.step(Some(&home), 0.01).status, Status::Servoing);
    // A twisted platform (0.9 rad about z) is much worse conditioned.
    let twisted = home * pose_from_vectors(Vector3::zeros(), Vector3::new(0.0, 0.0, 0.9));
    let c2 = gs.condition_number(&twisted);
    assert!(c2 > cond * 1.01, "{c2} vs {cond}");
    let c = ctl.step(Some(&twisted), 0.01);
    assert_eq!(c.status, Status::Stopped(StopReason::IllConditioned { condition: c2, max: cond * 1.01 }));
    assert_eq!(c.q_dot, [0.0; LEGS]);
    println!("home condition {cond:.2}, twisted {c2:.2}: {}", StopReason::IllConditioned { condition: c2, max: cond * 1.01 });
}

/// Mutation: `missing > max_missing_frames` for `>=` (controller.rs) holds a
/// third frame (`Holding { missing: 3 }` for `PoseLost`): fails.
#[test]
fn a_missing_pose_holds_then_rests_then_resumes() {
    let (gs, home, _) = hexapod();
    let start = home * table1_error().inverse();
    let config = ControllerConfig { max_missing_frames: 3, ..Default::default() };
    let mut ctl = Controller::new(gs, home, config).expect("ok");
    let first = ctl.step(Some(&start), 0.01);
    assert_eq!(first.status, Status::Servoing);
    assert!(first.q_dot.iter().any(|v| v.abs() > 1e-3));
    for missing in 1..3 {
        let c = ctl.step(None, 0.01);
        assert_eq!(c.status, Status::Holding { missing });
        assert_eq!(c.q_dot, first.q_dot);
    }
    for missing in 3..6 {
        let c = ctl.step(None, 0.01);
        assert_eq!(c.status, Status::PoseLost { missing });
        assert_eq!(c.q_dot, [0.0; LEGS]);
    }
    let back = ctl.step(Some(&start), 0.01);
    assert_eq!(back.status, Status::Servoing);
    assert_eq!(back.q_dot, first.q_dot);
    // After a rest, a single missing frame repeats zero velocity, not a stale command.
    let mut ctl2 = ctl.clone();
    ctl2.step(None, 0.01);
    ctl2.step(None, 0.01);
    ctl2.step(None, 0.01);
    assert_eq!(ctl2.step(None, 0.01).q_dot, [0.0; LEGS]);
}

#[test]
fn a_non_finite_pose_stops_the_motion() {
    let (gs, home, _) = hexapod();
    let mut ctl = Controller::new(gs, home, ControllerConfig::default()).expect("ok");
    let mut bad = home;
    bad.translation.vector.x = f64::NAN;
    assert_eq!(ctl.step(Some(&bad), 0.01).status, Status::Stopped(StopReason::NonFinite));
    assert!(ctl.step(Some(&home), 0.01).status.is_at_rest());
}

#[test]
fn bad_settings_are_refused_by_name() {
    let (gs, home, _) = hexapod();
    for (cfg, key) in [
        (ControllerConfig { max_leg_speed: 0.0, ..Default::default() }, "max_leg_speed"),
        (ControllerConfig { gain: Gain::Constant(-1.0), ..Default::default() }, "gain"),
        (ControllerConfig { max_missing_frames: 0, ..Default::default() }, "max_missing_frames"),
        (ControllerConfig { limits: Some(LegLimits::uniform(0.4, 0.3).into()), ..Default::default() }, "limits"),
    ] {
        let e = Controller::new(gs.clone(), home, cfg).expect_err(key).to_string();
        assert!(e.contains(key), "{e}");
    }
}

/// Mutation: the interaction inverse without its `−[t]× W⁻¹` coupling
/// block (interaction.rs) drifts 0.338 rad with the coarse model (limit 0.3): fails.
#[test]
fn converges_with_a_coarse_model() {
    // Calibration need not be accurate (section 4): A_i, B_i off by 5 mm
    // per axis still converge, to the same accuracy, only along another path.
    let (truth, home, _) = hexapod();
    let start = home * table1_error().inverse();
    let coarse = perturbed_geometry(&truth, 5e-3, 11);
    let config = ControllerConfig { max_leg_speed: 0.05, tolerance_translation: 1e-6, tolerance_rotation: 1e-5, ..Default::default() };
    let r = run(&coarse, &truth, home, start, config, 0.01, 10.0);
    let last = r.commands.last().expect("frames");
    assert_eq!(last.status, Status::Converged, "after {} s", r.times.last().copied().unwrap_or(0.0));
    println!("coarse model converged in {:.2} s", r.times.last().copied().unwrap_or(0.0));
    // The path is no longer exactly the screw, but close to it.
    let t0 = translation_part(&error_of(&table1_error())).normalize();
    let drift = r.errors.iter().filter(|s| translation_part(s).norm() > 1e-3).map(|s| translation_part(s).normalize().cross(&t0).norm()).fold(0.0, f64::max);
    println!("direction drift with a 5 mm model error: {drift:.3} rad");
    assert!(drift > 1e-4 && drift < 0.3, "{drift}");
}

/// Mutation: D_inv evaluated at the goal instead of the measured pose
/// (controller.rs) gives leg 0 q̇ 0.01272 against 0.00075 m/s by finite
/// differences (limit 1e-8): fails.
#[test]
fn the_body_twist_moves_the_pose_as_the_kinematics_says() {
    // The sign convention shared with jointfree-kinematics: q̇ = D_inv τ
    // for pose · exp(τ t). Finite differences of the leg lengths along the
    // controller's own twist agree with its q̇.
    let (gs, home, _) = hexapod();
    let start = home * table1_error().inverse();
    let mut ctl = Controller::new(gs.clone(), home, unsaturated(Gain::Constant(1.0))).expect("ok");
    let c = ctl.step(Some(&start), 0.01);
    let h = 1e-6;
    let qp = gs.leg_lengths(&(start * exp_twist(&(c.twist * h))));
    let qm = gs.leg_lengths(&(start * exp_twist(&(c.twist * -h))));
    for i in 0..LEGS {
        let fd = (qp[i] - qm[i]) / (2.0 * h);
        assert!((fd - c.q_dot[i]).abs() < 1e-8, "leg {i}: {fd} vs {}", c.q_dot[i]);
    }
}

/// Mutation: the settle window judged one frame short (`len + 1 <
/// settle_frames`, controller.rs) converges at frame 8 (expected 9): fails.
#[test]
fn convergence_averages_the_measurement_noise() {
    // Poses scattered ±3 tolerances around the goal converge (the mean is
    // at the goal); the same scatter around a point 2 tolerances off does not.
    let (gs, home, _) = hexapod();
    let config = ControllerConfig { tolerance_translation: 1e-5, tolerance_rotation: 1e-4, ..Default::default() };
    for (offset, expect) in [(0.0, true), (2e-5, false)] {
        let mut ctl = Controller::new(gs.clone(), home, config.clone()).expect("ok");
        let mut converged_at = None;
        for k in 0..40 {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let noise = pose_from_vectors(Vector3::new(offset + sign * 3e-5, 0.0, 0.0), Vector3::new(0.0, sign * 3e-4, 0.0));
            let c = ctl.step(Some(&(home * noise)), 0.01);
            if c.status == Status::Converged {
                converged_at.get_or_insert(k);
            }
        }
        println!("offset {offset:e}: converged at frame {converged_at:?}");
        assert_eq!(converged_at.is_some(), expect, "offset {offset}");
        if expect {
            assert_eq!(converged_at, Some(9), "the ten-frame window fills at frame 9");
        }
    }
}
