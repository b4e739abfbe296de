//! The joint-free calibration through one trait (#18 point 4): the same
//! generic code calibrates a Gough-Stewart platform and a Delta from images
//! at their stops, and gives what each mechanism's own method gives.

use jointfree_calib::synth::{delta_cad, delta_observations, delta_truth, limit_observations, DeltaErrors, DeltaSynthSpec, SynthSpec};
use jointfree_calib::{calibrate, calibrate_delta, CalibError, CalibParams, JointFreeCalibration, JointFreeResult, StopImage};
use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::{Delta, GoughStewart};
use jointfree_scene::Scenario;

/// Generic over the mechanism: what a command line or a rig's driver would
/// call, knowing only the trait.
fn joint_free<M: JointFreeCalibration<N>, const N: usize>(images: &[StopImage<N>], cad: Option<(&M, &M::Limits)>) -> Result<JointFreeResult<M, M::Limits, M::Report>, CalibError> {
    // A mechanism that needs its CAD model is refused without one.
    if M::NEEDS_CAD {
        assert!(M::calibrate_joint_free(images, None).is_err());
    }
    M::calibrate_joint_free(images, cad)
}

/// Mutation: the trait's hexapod impl mapping `Some(true)` to `LegState::Min`
/// swaps every leg's stops: the model differs from `calibrate`'s: fails.
#[test]
fn a_hexapod_through_the_trait_is_its_own_joint_free_method() {
    let s = Scenario::default_scenario();
    let data = limit_observations(&s.true_model(), &s.true_limits(), &s.home_pose(), &SynthSpec::default()).expect("synthetic set");
    let images: Vec<StopImage<6>> = data
        .observations
        .iter()
        .map(|o| StopImage { fixed_from_mobile: o.fixed_from_mobile, covariance: o.covariance, stops: o.legs.map(|l| (l != LegState::Free).then_some(l == LegState::Max)) })
        .collect();
    let r = joint_free::<GoughStewart, 6>(&images, None).expect("calibrates");
    let direct = calibrate(&data.observations, &CalibParams::default()).expect("calibrates");
    assert_eq!(r.model, direct.model());
    let truth = s.true_model();
    let worst = (0..6).map(|i| (r.model.a[i] - truth.a[i]).norm().max((r.model.b[i] - truth.b[i]).norm())).fold(0.0, f64::max);
    assert!(worst < 0.2e-3, "worst joint error {worst} m");
    for i in 0..6 {
        assert!((r.limits.min[i] - s.true_limits().min[i]).abs() < 0.2e-3 && (r.limits.max[i] - s.true_limits().max[i]).abs() < 0.2e-3, "leg {i} stops");
    }
}

/// Mutation: the Delta impl passing the true stops' labels reversed
/// (`stops.map(|s| s.map(|b| !b))`) fits elbows swapped between stops: the
/// model differs from `calibrate_delta`'s: fails.
#[test]
fn a_delta_through_the_trait_is_its_own_joint_free_method_and_needs_its_cad() {
    let (cad, cad_limits, home) = delta_cad().expect("cad");
    let (truth, limits) = delta_truth(&cad, &cad_limits, &DeltaErrors::default(), 4).expect("truth");
    let data = delta_observations(&truth, &limits, &home, &DeltaSynthSpec::vision_like(4)).expect("images");
    let images: Vec<StopImage<3>> = data.observations.iter().map(|o| StopImage { fixed_from_mobile: o.fixed_from_mobile, covariance: o.covariance, stops: o.stops }).collect();
    let e = Delta::calibrate_joint_free(&images, None).expect_err("no CAD").to_string();
    assert!(e.contains("CAD") && e.contains("l_i"), "{e}");
    let r = joint_free::<Delta, 3>(&images, Some((&cad, &cad_limits))).expect("calibrates");
    let direct = calibrate_delta(&data.observations, &cad, &cad_limits).expect("calibrates");
    assert_eq!(r.model, direct.model);
    assert_eq!(r.limits, direct.limits);
    // The forearms the stops identify, against the truth.
    for i in 0..3 {
        let err = (r.model.forearm[i] - truth.forearm[i]).abs();
        assert!(err < 5.0 * r.report.arms[i].sigma_forearm, "arm {i}: L error {err} m, σ {}", r.report.arms[i].sigma_forearm);
    }
}
