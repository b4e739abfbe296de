//! The model monitor and the differential method on the simulated robot
//! driven by known leg velocities, its true poses seen with known noise.

use jointfree_calib::differential::{calibrate_differential, RunFrame};
use jointfree_calib::synth::{limit_observations, SynthSpec};
use jointfree_calib::{calibrate, CalibParams};
use jointfree_calib::monitor::{Monitor, MonitorConfig};
use jointfree_kinematics::robot::{ActuatorModel, Drift, SimulatedRobot};
use jointfree_kinematics::se3::exp_twist;
use jointfree_kinematics::{GoughStewart, Isometry3, Matrix6, Vector3, Vector6, LEGS};
use jointfree_scene::Scenario;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

const PERIOD: f64 = 0.01;
const SIGMA_T: f64 = 3e-6;
const SIGMA_R: f64 = 3e-5;

/// Leg velocities that sweep the workspace: a sum of slow sines per leg,
/// pulled back toward mid-stroke, applied one frame late as the rig does.
fn excitation(t: f64, q: &[f64; LEGS], mid: &[f64; LEGS], phase: f64) -> [f64; LEGS] {
    std::array::from_fn(|i| {
        let f = 0.15 + 0.07 * i as f64;
        0.03 * (std::f64::consts::TAU * f * t + phase + i as f64).sin() + 0.015 * (std::f64::consts::TAU * 0.4 * t * (1.0 + 0.1 * i as f64) + 2.0 * phase).cos() - 1.0 * (q[i] - mid[i])
    })
}

/// A run of `seconds` on the default scenario's robot: frames with noisy
/// poses and their covariance, and the commands sent.
fn record(actuators: ActuatorModel, drift: Option<Drift>, seconds: f64, seed: u64) -> (Vec<RunFrame>, GoughStewart) {
    let s = Scenario::default_scenario();
    let truth = s.true_model();
    let mut robot = SimulatedRobot::new(truth.clone(), s.true_limits(), actuators, s.home_pose(), 1e-3, seed).expect("robot");
    if let Some(d) = drift {
        robot.schedule_drift(d).expect("drift");
    }
    let mid = s.true_limits().mid();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let cov = Matrix6::from_diagonal(&Vector6::new(SIGMA_T * SIGMA_T, SIGMA_T * SIGMA_T, SIGMA_T * SIGMA_T, SIGMA_R * SIGMA_R, SIGMA_R * SIGMA_R, SIGMA_R * SIGMA_R));
    let mut frames = Vec::new();
    let mut pending = [0.0; LEGS];
    let phase = seed as f64;
    for _ in 0..(seconds / PERIOD).round() as usize {
        let t = robot.time();
        let n = Vector6::from_fn(|i, _| rng.sample::<f64, _>(StandardNormal) * if i < 3 { SIGMA_T } else { SIGMA_R });
        let measured: Isometry3<f64> = robot.pose() * exp_twist(&n);
        let sent = excitation(t, &robot.leg_lengths(), &mid, phase);
        frames.push(RunFrame { time: t, measured: Some((measured, cov)), sent });
        robot.apply(&pending, PERIOD).expect("apply");
        pending = sent;
    }
    (frames, truth)
}

fn run_monitor(frames: &[RunFrame], model: &GoughStewart, sigma: f64, actuators: ActuatorModel) -> Monitor {
    let mut m = Monitor::new(model.clone(), [[sigma; 3]; LEGS], [[sigma; 3]; LEGS], PERIOD, MonitorConfig::new(actuators));
    for f in frames {
        m.observe(f.time, f.measured, &f.sent);
    }
    m
}

/// With the true model, the scenario's drives and known pose noise: no
/// alarm over 8 runs of 6 s (each leg tested about 550 times a run), and
/// the residual χ² per degree of freedom near 1 (the noise model is honest).
/// Mutation: the command latency taken as 0 frames (MonitorConfig::new),
/// or the projected pose variance halved (`Monitor::observation`): alarms,
/// fails.
#[test]
fn the_true_model_raises_no_alarm_and_its_residuals_match_the_noise() {
    let act = Scenario::default_scenario().actuators;
    let mut chi = Vec::new();
    for seed in 0..8 {
        let (frames, truth) = record(act, None, 6.0, seed);
        let m = run_monitor(&frames, &truth, 0.0, act);
        assert!(m.alarms().is_empty(), "seed {seed}: {:?}", m.alarms().iter().map(|a| (a.leg, a.t, a.test)).collect::<Vec<_>>());
        for i in 0..LEGS {
            assert!(m.informative_frames(i) > 400, "seed {seed} leg {}: {} informative frames", i + 1, m.informative_frames(i));
            let e = m.estimate(i).expect("an estimate");
            chi.push(e.chi2 / e.dof as f64);
        }
    }
    let mean = chi.iter().sum::<f64>() / chi.len() as f64;
    println!("χ²/dof over 48 legs: mean {mean:.3}, range {:.3}-{:.3}", chi.iter().copied().fold(f64::INFINITY, f64::min), chi.iter().copied().fold(0.0, f64::max));
    // Each χ²/dof has about 95 degrees of freedom (sd 0.145).
    assert!((0.85..1.15).contains(&mean), "mean χ²/dof {mean}");
}

/// A 1 mm shift of one platform joint at t = 2 s, mid-motion: flagged on
/// that leg and no other within 0.1 s, the change placed within a frame, and
/// the shift estimated within 3σ (its reported 1σ) on every axis.
/// Mutation: the change point pinned at the alarm's frame minus 0.1 s:
/// placed at 1.91 s, fails.
#[test]
fn a_shifted_platform_joint_is_flagged_on_its_leg_and_sized() {
    let act = Scenario::default_scenario().actuators;
    let cases = [(2usize, Vector3::new(1e-3, 0.0, 0.0)), (0, Vector3::new(0.0, 1e-3, 0.0)), (4, Vector3::new(0.0, 0.0, -1e-3)), (5, Vector3::new(-0.6e-3, 0.6e-3, 0.5e-3))];
    for (k, (leg, shift)) in cases.into_iter().enumerate() {
        let (frames, truth) = record(act, Some(Drift { leg, shift, at: 2.0 }), 5.0, 10 + k as u64);
        let m = run_monitor(&frames, &truth, 0.0, act);
        let a = m.alarms();
        assert_eq!(a.iter().map(|a| a.leg).collect::<Vec<_>>(), vec![leg], "case {k}: {:?}", a.iter().map(|a| (a.leg, a.t, a.test)).collect::<Vec<_>>());
        assert!(a[0].t >= 2.0 && a[0].t <= 2.1, "case {k}: alarm at {} s", a[0].t);
        assert!((2.0..=2.011).contains(&a[0].changed_at), "case {k}: change placed at {} s", a[0].changed_at);
        let e = m.estimate(leg).expect("estimate");
        assert_eq!(e.determined, 3, "case {k}");
        let err = e.shift - shift;
        let sig = e.sigma();
        println!("case {k}: leg {} alarm {:.3} s ({:?}), shift {:?} µm ± {:?}", leg + 1, a[0].t, a[0].test, (e.shift * 1e6).as_slice(), (sig * 1e6).as_slice());
        for ax in 0..3 {
            assert!(err[ax].abs() < 3.0 * sig[ax], "case {k} axis {ax}: error {:.1} µm, 1σ {:.1} µm", err[ax] * 1e6, sig[ax] * 1e6);
        }
        assert!(err.norm() < 0.1e-3, "case {k}: error {:.1} µm", err.norm() * 1e6);
    }
}

/// The differential method (eq. 18-19) from 3 recorded runs of 6 s,
/// started from the CAD model (1.7 mm off per joint): every A_i, B_i
/// within 3.5σ of the truth per axis (σ as reported), and the same rig's
/// joint-limit calibration (eq. 30, 64 poses with the same pose noise)
/// for comparison.
/// Mutation: the dead band left out of the drive model (`LegDrive::step`):
/// χ²/dof 52 on leg 1, fails.
#[test]
fn the_differential_method_recovers_the_joints_from_recorded_motion() {
    let s = Scenario::default_scenario();
    let act = s.actuators;
    let runs: Vec<Vec<RunFrame>> = (0..3).map(|seed| record(act, None, 6.0, 20 + seed).0).collect();
    let truth = s.true_model();
    let est = calibrate_differential(&runs, &s.nominal_model(), &MonitorConfig::new(act)).expect("calibrates");
    let mut worst: f64 = 0.0;
    let (mut ea, mut eb) = (0.0, 0.0);
    for (i, l) in est.legs.iter().enumerate() {
        let (da, db) = (l.a - truth.a[i], l.b - truth.b[i]);
        ea += da.norm_squared();
        eb += db.norm_squared();
        for ax in 0..3 {
            worst = worst.max((da[ax] / l.sigma_a[ax]).abs()).max((db[ax] / l.sigma_b[ax]).abs());
        }
        println!("leg {}: cond {:.0}, weakest 1σ {:.1} µm, χ²/dof {:.2}, |ΔA| {:.1} µm, |ΔB| {:.1} µm", i + 1, l.condition, l.weakest_sigma * 1e6, l.chi2_per_dof, da.norm() * 1e6, db.norm() * 1e6);
        assert!((0.8..1.25).contains(&l.chi2_per_dof), "leg {}: χ²/dof {}", i + 1, l.chi2_per_dof);
    }
    let (ra, rb) = ((ea / 6.0).sqrt(), (eb / 6.0).sqrt());
    // Eq. 30 on the same rig and truth, the same pose noise, 64 joint-limit poses.
    let spec = SynthSpec { translation_sigma: Vector3::repeat(SIGMA_T), rotation_sigma: Vector3::repeat(SIGMA_R), encoders: None, seed: 3, ..SynthSpec::default() };
    let data = limit_observations(&truth, &s.true_limits(), &s.home_pose(), &spec).expect("synthetic limits");
    let eq30 = calibrate(&data.observations, &CalibParams::default()).expect("eq. 30");
    let (mut fa, mut fb) = (0.0, 0.0);
    for (i, l) in eq30.legs.iter().enumerate() {
        fa += (l.a - truth.a[i]).norm_squared();
        fb += (l.b - truth.b[i]).norm_squared();
    }
    let (fa, fb) = ((fa / 6.0).sqrt(), (fb / 6.0).sqrt());
    println!("differential, 3 runs x 6 s: A RMS {:.1} µm, B RMS {:.1} µm; eq. 30, 64 poses: A {:.1} µm, B {:.1} µm; worst error {worst:.2}σ", ra * 1e6, rb * 1e6, fa * 1e6, fb * 1e6);
    assert!(worst < 3.5, "worst error {worst:.2}σ");
}
