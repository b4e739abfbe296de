//! The Delta's joint-free calibration against ground truth: synthetic stop
//! images of the sample Delta (CAD + manufacturing errors), driven by
//! `SimulatedDelta::drive_to_stops`. Printed figures: run with
//! `cargo test --release -p jointfree-calib --test delta -- --nocapture`.

use jointfree_calib::synth::{delta_cad, delta_observations, delta_truth, DeltaErrors, DeltaSynthData, DeltaSynthSpec};
use jointfree_calib::*;
use jointfree_kinematics::se3::perturb_translation_rotation;
use jointfree_kinematics::{ArmLimits, Delta, Isometry3, Vector3, Vector6, DELTA_LEGS};
use nalgebra::{Rotation3, SVector, Translation3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type V7 = SVector<f64, 7>;

/// A true Delta of seed `seed`, its stops, the CAD and the CAD's stops and home.
struct Case {
    cad: Delta,
    cad_limits: ArmLimits,
    home: Isometry3<f64>,
    truth: Delta,
    limits: ArmLimits,
}

fn case(seed: u64, errors: &DeltaErrors) -> Case {
    let (cad, cad_limits, home) = delta_cad().expect("the sample design");
    let (truth, limits) = delta_truth(&cad, &cad_limits, errors, 1000 + seed).expect("valid truth");
    Case { cad, cad_limits, home, truth, limits }
}

impl Case {
    fn data(&self, spec: &DeltaSynthSpec) -> DeltaSynthData {
        delta_observations(&self.truth, &self.limits, &self.home, spec).expect("the sequence is reachable")
    }
    fn calibrate(&self, obs: &[DeltaObservation]) -> DeltaCalibration {
        calibrate_delta(obs, &self.cad, &self.cad_limits).expect("calibrates")
    }
    /// The gauge-free truth of arm i: (E^min − R0 B_i, E^max − R0 B_i, L_i).
    fn true_params(&self, arm: usize) -> V7 {
        let r0 = self.home.rotation;
        let lo = self.truth.elbow(arm, self.limits.min[arm]) - r0 * self.truth.b[arm];
        let hi = self.truth.elbow(arm, self.limits.max[arm]) - r0 * self.truth.b[arm];
        V7::from_iterator(lo.iter().chain(hi.iter()).copied().chain([self.truth.forearm[arm]]))
    }
    /// The same combination from a calibration (its E^s in the CAD-B gauge).
    fn estimated(&self, c: &ArmCalibration) -> V7 {
        let r0 = self.home.rotation;
        let lo = c.lower.elbow - r0 * self.cad.b[c.arm];
        let hi = c.upper.elbow - r0 * self.cad.b[c.arm];
        V7::from_iterator(lo.iter().chain(hi.iter()).copied().chain([c.forearm]))
    }
}

fn error7(k: &Case, c: &ArmCalibration) -> V7 {
    k.estimated(c) - k.true_params(c.arm)
}

fn chi2(k: &Case, c: &ArmCalibration) -> f64 {
    let e = error7(k, c);
    (e.transpose() * c.covariance.try_inverse().expect("regular covariance") * e)[0]
}

/// RMS over the six elbow coordinates (both stops) of the gauge-free error, metres.
fn elbow_rms(e: &V7) -> f64 {
    (e.fixed_rows::<6>(0).norm_squared() / 6.0).sqrt()
}

/// Seeds 0..16, or `DELTA_SEEDS=a` for a..a + 16 (to measure the spread
/// of the figures over other sets of data).
fn seeds() -> std::ops::Range<u64> {
    let a = std::env::var("DELTA_SEEDS").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
    a..a + 16
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

/// Random workspace poses of the truth: home translated by up to ±5 cm per
/// axis, kept where every true arm angle is inside its stops.
fn workspace_poses(truth: &Delta, limits: &ArmLimits, home: &Isometry3<f64>, n: usize, seed: u64) -> Vec<Isometry3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    while out.len() < n {
        let d = Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
        let pose = Translation3::from(d) * home;
        if let Ok(q) = truth.joint_angles(&pose) {
            if limits.check(&q).is_ok() && truth.d_inv(&pose).is_ok() {
                out.push(pose);
            }
        }
    }
    out
}

/// RMS and largest relative error of D_inv's translation columns,
/// ‖ΔD‖_F / ‖D‖_F per pose, of `model` against `truth`.
fn d_inv_error(model: &Delta, truth: &Delta, poses: &[Isometry3<f64>]) -> (f64, f64) {
    let mut rel = Vec::new();
    for p in poses {
        let dt = truth.d_inv(p).expect("regular").fixed_columns::<3>(0).into_owned();
        let dm = model.d_inv(p).expect("the calibrated model reaches the pose").fixed_columns::<3>(0).into_owned();
        rel.push((dm - dt).norm() / dt.norm());
    }
    ((rel.iter().map(|r| r * r).sum::<f64>() / rel.len() as f64).sqrt(), rel.iter().copied().fold(0.0, f64::max))
}

/// The true arm `arm` turned by `tilt` about the chord between its two stop
/// elbows and given the radius l + `dl` in that plane, through the same two
/// elbows: (model, stops). Computed here, independently of
/// `arm_through_elbows`.
fn through_same_elbows(k: &Case, arm: usize, tilt: f64, dl: f64) -> (Delta, ArmLimits) {
    let (t, lim) = (&k.truth, &k.limits);
    let (e0, e1) = (t.elbow(arm, lim.min[arm]), t.elbow(arm, lim.max[arm]));
    let turn = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(e1 - e0), tilt);
    let mut m = t.clone();
    m.a[arm] = e0 + turn * (t.a[arm] - e0);
    m.x[arm] = turn * t.x[arm];
    m.y[arm] = turn * t.y[arm];
    // New radius: the centre slides along the chord's perpendicular bisector.
    let l = t.arm[arm] + dl;
    let mid = 0.5 * (e0 + e1);
    let half = 0.5 * (e1 - e0).norm();
    let towards = (m.a[arm] - mid).normalize();
    m.a[arm] = mid + towards * (l * l - half * half).sqrt();
    m.arm[arm] = l;
    let angle = |e: Vector3<f64>| {
        let v = e - m.a[arm];
        v.dot(&m.y[arm]).atan2(v.dot(&m.x[arm]))
    };
    let mut limits = *lim;
    limits.min[arm] = angle(e0);
    limits.max[arm] = angle(e1);
    assert!((m.elbow(arm, limits.min[arm]) - e0).norm() < 1e-12 && (m.elbow(arm, limits.max[arm]) - e1).norm() < 1e-12);
    (m, limits)
}

/// Exact data (no pose noise, exact stops): the closed form and the
/// solution give the truth's gauge-free numbers to rounding, and the model
/// built from them puts its elbows on them at its stops.
/// Mutations: the factor 2 dropped from one column of the closed form
/// (`2.0 * d.x` → `d.x` in `sphere_closed_form`) leaves a start residual of
/// 1.1e-3 m (the CAD start then wins; bound 1e-9 m): fails; the upper rows
/// reading E^min (`residual`) leave 0.13 m: fails; the CAD normal not
/// projected off the chord (`arm_through_elbows`) gives a non-orthonormal
/// x, y, refused by `Delta::validate`: fails.
#[test]
fn exact_data_give_the_truth() {
    let k = case(0, &DeltaErrors::default());
    let spec = DeltaSynthSpec { limit_repeatability: 0.0, pose_covariance: nalgebra::Matrix6::zeros(), attach_covariance: false, ..DeltaSynthSpec::vision_like(0) };
    let d = k.data(&spec);
    let c = k.calibrate(&d.observations);
    for a in &c.arms {
        let e = error7(&k, a);
        assert!(a.start_rms < 1e-9, "arm {}: closed-form start residual {:e} m", a.arm, a.start_rms);
        assert!(e.amax() < 1e-9, "arm {}: error {e}", a.arm);
        assert!(a.outliers.is_empty(), "arm {}: outliers {:?}", a.arm, a.outliers);
        let i = a.arm;
        assert!((c.model.elbow(i, k.cad_limits.min[i]) - a.lower.elbow).norm() < 1e-12);
        assert!((c.model.elbow(i, c.limits.max[i]) - a.upper.elbow).norm() < 1e-12);
        assert!((c.model.arm[i] - k.cad.arm[i]).abs() < 1e-15);
    }
    // Every stop image satisfies the calibrated model at its stops.
    for o in &d.observations {
        let q: [f64; DELTA_LEGS] = std::array::from_fn(|i| match o.stops[i] {
            Some(true) => c.limits.max[i],
            _ => c.limits.min[i],
        });
        let r = c.model.constraint_residuals(&o.fixed_from_mobile, &q);
        for (i, (r, stop)) in r.iter().zip(&o.stops).enumerate() {
            if stop.is_some() {
                assert!(r.abs() < 1e-9, "arm {i}: residual {r:e} m");
            }
        }
    }
}

/// Calibrations of seeds `seeds` at vision-like noise: per seed the case,
/// the data, the calibration from the measured poses and the true-pose floor.
fn monte_carlo(seeds: std::ops::Range<u64>) -> Vec<(Case, DeltaSynthData, DeltaCalibration, DeltaCalibration)> {
    seeds
        .map(|seed| {
            let k = case(seed, &DeltaErrors::default());
            let d = k.data(&DeltaSynthSpec::vision_like(seed));
            let noisy = k.calibrate(&d.observations);
            let floor = k.calibrate(&d.with_true_poses());
            (k, d, noisy, floor)
        })
        .collect()
}

/// The CAD arm length, metres (the truth's is within a few tenths of a mm).
fn k_arm() -> f64 {
    delta_cad().expect("the sample design").0.arm[0]
}

/// The 0.999 bound of an arm's χ² = eᵀ C⁻¹ e (7 unknowns). C carries a
/// variance component estimated from the arm's n − 7 = 19 degrees of freedom
/// (26 images), so the statistic is 7·F(7, 19), not χ²_7 (0.999 quantile
/// 24.3): its 0.999 quantile is 40.9 (from the Beta(3.5, 9.5) quantile of
/// X / (X + 19)). Where the pose covariance dominates it tends to χ²_7,
/// which this bound covers.
const CHI2_7_999: f64 = 40.9;

/// Two-sided 0.999 band (normal approximation, ±3.29 sd) of the sum of
/// `arms` independent 7·F(7, dof) statistics: mean 7 dof / (dof − 2),
/// variance 49 · 2 dof² (dof + 5) / (7 (dof − 2)² (dof − 4)) each. It also
/// covers the sum of χ²_7 (mean 7, variance 14) where the pose covariance
/// dominates.
fn pooled_band(arms: usize, dof: f64) -> (f64, f64) {
    let (n, m) = (arms as f64, 7.0 * dof / (dof - 2.0));
    let v = 49.0 * 2.0 * dof * dof * (dof + 5.0) / (7.0 * (dof - 2.0).powi(2) * (dof - 4.0));
    (n * m - 3.29 * (n * v).sqrt(), n * m + 3.29 * (n * v).sqrt())
}

/// Over 16 seeds (48 arms): each arm's gauge-free error (E^s − R0 B_i, L_i)
/// against the truth within the 0.999 bound of eᵀC⁻¹e for its reported
/// covariance C (7·F(7, 19): see [`CHI2_7_999`]), the pooled sum within its
/// two-sided 0.999 band (a covariance too small or too large fails), for
/// the measured poses and for the true-pose floor; the floor's stop scatter
/// against the truth's; and the RMS elbow error against the floor's.
/// Mutations: the covariance halved (`info.try_inverse()` · 0.5 in
/// `calibrate_arm`) gives an arm's 43.7 (bound 40.9): fails; · 1.6, a
/// pooled 230 (band 255-496): fails; the stop-scatter component dropped
/// (`s2` · 0 in `variances`) leaves only the pose covariance: 6e20 on the
/// floor (no pose covariance): fails; the Jacobian's L column −0.5 for −1
/// (`jacobian_row`): 392: fails. (A uniform scatter gain for (u·τ)² passes:
/// pooled 360; the gain varies little over these images.) Over 4 other sets
/// of 16 seeds (`DELTA_SEEDS=16`, 32, 48, 64) the pooled sums were 344-392
/// (floor 352-410; expected 375); the set from 32 stops at a floor arm of
/// 43.8, about as often as 96 arms at a 0.999 bound allow (9 %).
#[test]
fn errors_within_their_covariance_and_near_the_floor() {
    let runs = monte_carlo(seeds());
    let (mut pooled, mut pooled_floor, mut arms) = (0.0, 0.0, 0usize);
    let (mut en, mut ef, mut ln, mut lf, mut cn, mut cf) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut per_seed = Vec::new();
    let mut scatter2 = 0.0;
    for (k, _, noisy, floor) in &runs {
        let (mut sn, mut sf) = (0.0, 0.0);
        for (a, f) in noisy.arms.iter().zip(&floor.arms) {
            let (x, xf) = (chi2(k, a), chi2(k, f));
            assert!(x <= CHI2_7_999 && xf <= CHI2_7_999, "arm {}: χ² {x:.1}, floor {xf:.1} (bound {CHI2_7_999})", a.arm);
            pooled += x;
            pooled_floor += xf;
            arms += 1;
            let (e, e_f) = (error7(k, a), error7(k, f));
            sn += elbow_rms(&e).powi(2);
            sf += elbow_rms(&e_f).powi(2);
            ln += e[6] * e[6];
            lf += e_f[6] * e_f[6];
            cn += (0..6).map(|j| a.covariance[(j, j)]).sum::<f64>() / 6.0;
            cf += (0..6).map(|j| f.covariance[(j, j)]).sum::<f64>() / 6.0;
            scatter2 += f.stop_scatter.powi(2);
        }
        en += sn;
        ef += sf;
        per_seed.push((sn / sf).sqrt());
    }
    let (lo, hi) = pooled_band(arms, 19.0);
    println!("pooled χ² over {arms} arms: {pooled:.1}, floor {pooled_floor:.1} (0.999 band {lo:.0}-{hi:.0}; χ²_{} would give p {:.3}, {:.3})", 7 * arms, chi2_sf(pooled, 7.0 * arms as f64), chi2_sf(pooled_floor, 7.0 * arms as f64));
    assert!((lo..hi).contains(&pooled) && (lo..hi).contains(&pooled_floor), "pooled χ² {pooled:.1}, floor {pooled_floor:.1}: band {lo:.0}-{hi:.0}");
    let n = arms as f64;
    let ratio = (en / ef).sqrt();
    let (m, sd) = mean_sd(&per_seed);
    println!(
        "elbow RMS error {:.1} µm vs floor {:.1} µm: {ratio:.3}x (covariances predict {:.3}x); per seed {m:.3} ± {sd:.3}, range {:.3}-{:.3}",
        (en / n).sqrt() * 1e6,
        (ef / n).sqrt() * 1e6,
        (cn / cf).sqrt(),
        per_seed.iter().copied().fold(f64::INFINITY, f64::min),
        per_seed.iter().copied().fold(0.0, f64::max)
    );
    println!("forearm RMS error {:.1} µm vs floor {:.1} µm", (ln / n).sqrt() * 1e6, (lf / n).sqrt() * 1e6);
    // The floor's scatter component against the truth, l_i σ_q = 0.25 m ·
    // 4e-5 rad = 10 µm: pooled over 48 arms of 19 dof its RMS has a 1σ of
    // 2.3 %, so ±10 % is 4 sd.
    let scatter = (scatter2 / n).sqrt();
    let expected = k_arm() * DeltaSynthSpec::vision_like(0).limit_repeatability;
    println!("stop scatter from the floor's residuals {:.2} µm (truth {:.2} µm)", scatter * 1e6, expected * 1e6);
    assert!((scatter / expected - 1.0).abs() < 0.1, "stop scatter {scatter:e} m against {expected:e} m");
    // Over 5 sets of 16 seeds (0..80) the pooled ratio was 1.004, 1.064,
    // 1.185, 0.958, 1.035 (mean 1.049, sd 0.086): the limit is mean + 4 sd.
    jointfree_figures::figure!("accuracy.calib.delta.floor_ratio", ratio)
        .what("Delta joint-free calibration vs its true-pose floor, elbows at the stops (E^s − R0 B_i), 3 µm / 30 µrad pose noise, 10 µm stops, 16 data sets")
        .unit("x")
        .spread(per_seed.iter().copied().fold(f64::INFINITY, f64::min), per_seed.iter().copied().fold(0.0, f64::max))
        .at_most(1.39, "mean + 4 sd of 5 sets of 16 data sets")
        .check();
}

/// The identifiability report: per arm the condition number of the 7x7
/// information, the 1σ of each unknown and of the weakest direction;
/// then the refusals. Mutations: the condition number from the
/// eigenvalues' square roots (the Jacobian's, not the information's) gives
/// 156: fails the band; the count check at 3 (`pts.len() < 3`) lets 3
/// images through to the coplanarity check (3 points are coplanar), the
/// wrong error: fails; the coplanarity check removed lets the noisy circle
/// calibrate (condition 4.3e4: the shared L from the other stop fixes the
/// centre up to its mirror image through the circle's plane, which fits as
/// well; the start picks one): fails.
#[test]
fn identifiability_report_and_refusals() {
    let runs = monte_carlo(0..8);
    let names = ["Emin.x", "Emin.y", "Emin.z", "Emax.x", "Emax.y", "Emax.z", "L"];
    let (mut conds, mut weakest) = (Vec::new(), Vec::new());
    for (seed, (_, _, c, _)) in runs.iter().enumerate() {
        for a in &c.arms {
            conds.push(a.condition_number);
            weakest.push(a.weakest_sigma);
            if seed == 0 {
                let sig: Vec<String> = (0..7).map(|j| format!("{} {:.1}", names[j], a.covariance[(j, j)].sqrt() * 1e6)).collect();
                let dir: Vec<String> = (0..7).filter(|j| a.weakest_direction[*j].abs() >= 0.1).map(|j| format!("{:+.2} {}", a.weakest_direction[j], names[j])).collect();
                println!(
                    "arm {}: {}+{} images, condition {:.3e}, weakest 1σ {:.1} µm along [{}]; 1σ (µm): {}; stop scatter {:.1} µm, residual RMS {:.1} µm, upper stop at {:.4} rad",
                    a.arm,
                    a.lower.images.len(),
                    a.upper.images.len(),
                    a.condition_number,
                    a.weakest_sigma * 1e6,
                    dir.join(" "),
                    sig.join(", "),
                    a.stop_scatter * 1e6,
                    a.rms_residual * 1e6,
                    a.upper_angle
                );
            }
        }
    }
    let (cm, csd) = mean_sd(&conds);
    let (wm, wsd) = mean_sd(&weakest);
    println!("condition {cm:.4e} ± {csd:.2e}, weakest 1σ {:.1} ± {:.1} µm over {} arms", wm * 1e6, wsd * 1e6, conds.len());
    // Over 80 seeds the condition numbers were 2.39e4-2.59e4 (mean 2.48e4,
    // sd 2.5e2 on 24 arms: ±4 sd is 2.38e4-2.58e4; the band is the 80-seed
    // range widened by 0.2e4) and the weakest 1σ 0.15-0.33 mm (244 ± 45 µm:
    // mean + 4 sd 0.42 mm; the stop scatter drawn per data set scales it).
    for (&c, &w) in conds.iter().zip(&weakest) {
        assert!((2.2e4..2.8e4).contains(&c), "condition {c:.3e}");
        assert!(w < 4.5e-4, "weakest 1σ {w:.3e} m");
    }

    // Refusals, each naming the arm and the stop.
    let (k, d, _, _) = &runs[0];
    let mut few = d.observations.clone();
    let mut kept = 0;
    for o in few.iter_mut().filter(|o| o.stops[1] == Some(true)) {
        kept += 1;
        if kept > 3 {
            o.stops[1] = None;
        }
    }
    let err = calibrate_delta(&few, &k.cad, &k.cad_limits).expect_err("3 images at a stop");
    assert_eq!(err, CalibError::TooFewAtStop { arm: 1, stop: "upper", found: 3, needed: 4 });
    assert!(err.to_string().starts_with("arm 1: 3 images at its upper stop"), "{err}");

    // Arm 2's upper-stop images replaced by 9 on one circle of its true
    // sphere (coplanar but for the pose noise).
    let mut flat = d.observations.clone();
    let upper: Vec<usize> = (0..flat.len()).filter(|&j| flat[j].stops[2] == Some(true)).collect();
    let axis = upper.iter().map(|&j| (d.true_poses[j] * nalgebra::Point3::from(k.truth.b[2])).coords - k.truth.elbow(2, k.limits.max[2])).sum::<Vector3<f64>>().normalize();
    for &j in &upper {
        flat[j].stops[2] = None;
    }
    let r0 = k.home.rotation;
    let centre = k.truth.elbow(2, k.limits.max[2]) - r0 * k.truth.b[2];
    let (u, v) = (axis.cross(&Vector3::x()).normalize(), axis.cross(&axis.cross(&Vector3::x())).normalize());
    let (radius, big_l) = (0.03, k.truth.forearm[2]);
    let spec = DeltaSynthSpec::vision_like(0);
    let chol = spec.pose_covariance.cholesky().expect("positive definite").l();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut exact = flat.clone();
    for m in 0..9 {
        let phi = m as f64 * 2.0 * std::f64::consts::PI / 9.0;
        // B_i in the CAD's gauge: the calibration sees R0 B_cad + t.
        let p = centre + axis * (big_l * big_l - radius * radius).sqrt() + (u * phi.cos() + v * phi.sin()) * radius - r0 * k.cad.b[2];
        let pose = Isometry3::from_parts(Translation3::from(p), r0);
        let noise = chol * Vector6::from_fn(|_, _| rng.sample::<f64, _>(rand_distr::StandardNormal));
        let stops = [None, None, Some(true)];
        flat.push(DeltaObservation { fixed_from_mobile: perturb_translation_rotation(&pose, &noise), covariance: Some(spec.pose_covariance), stops });
        exact.push(DeltaObservation { fixed_from_mobile: pose, covariance: None, stops });
    }
    let err = calibrate_delta(&flat, &k.cad, &k.cad_limits).expect_err("coplanar stop");
    assert!(matches!(err, CalibError::CoplanarStop { arm: 2, stop: "upper", .. }), "{err}");
    assert!(err.to_string().starts_with("arm 2: the images at its upper stop are coplanar"), "{err}");
    // The same circle without noise or covariance: exactly coplanar, refused too.
    let err = calibrate_delta(&exact, &k.cad, &k.cad_limits).expect_err("exactly coplanar stop");
    assert!(matches!(err, CalibError::CoplanarStop { arm: 2, stop: "upper", .. }), "{err}");
}

/// What the data cannot tell: on exact data, each arm's circle turned by
/// 10 mrad about its chord, or given a radius 1 mm longer, through the same
/// two stop elbows (computed here) fits every stop image as well as the
/// truth does (residuals equal to 1e-12 m), while a 10 mrad turn about the
/// chord's perpendicular does not (≥ 10 µm). What it costs D_inv: measured
/// on random workspace poses, slope per unit of each.
/// Started from any of these arms, the calibration rebuilds it (A_i, x_i,
/// y_i, the upper stop angle to 1e-9). Mutation: `arm_through_elbows` with
/// its centre on the far side of the chord (the sign test of `e` reversed):
/// A off by 0.46 m: fails. (The residual equalities are the test's own
/// computation, checked against the control turn, which must change them.)
#[test]
fn unidentified_directions_leave_the_residuals_and_cost_d_inv() {
    let k = case(0, &DeltaErrors::default());
    let spec = DeltaSynthSpec { limit_repeatability: 0.0, pose_covariance: nalgebra::Matrix6::zeros(), attach_covariance: false, ..DeltaSynthSpec::vision_like(0) };
    let d = k.data(&spec);
    let residuals = |m: &Delta, lim: &ArmLimits, arm: usize| -> Vec<f64> {
        d.observations
            .iter()
            .filter_map(|o| {
                let q = [if o.stops[arm]? { lim.max[arm] } else { lim.min[arm] }; DELTA_LEGS];
                Some(m.constraint_residuals(&o.fixed_from_mobile, &q)[arm])
            })
            .collect()
    };
    for arm in 0..DELTA_LEGS {
        let base = residuals(&k.truth, &k.limits, arm);
        for (tilt, dl) in [(1e-2, 0.0), (0.0, 1e-3), (1e-2, 1e-3)] {
            let (m, lim) = through_same_elbows(&k, arm, tilt, dl);
            let r = residuals(&m, &lim, arm);
            let diff = base.iter().zip(&r).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(diff < 1e-12, "arm {arm}, tilt {tilt}, δl {dl}: residuals changed by {diff:e} m");
        }
        // Control: a turn about the chord's perpendicular moves the elbows.
        let (e0, e1) = (k.truth.elbow(arm, k.limits.min[arm]), k.truth.elbow(arm, k.limits.max[arm]));
        let perp = (e1 - e0).cross(&(k.truth.a[arm] - e0)).normalize();
        let turn = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(perp), 1e-2);
        let mut m = k.truth.clone();
        m.a[arm] = e0 + turn * (k.truth.a[arm] - e0);
        m.x[arm] = turn * k.truth.x[arm];
        m.y[arm] = turn * k.truth.y[arm];
        let r = residuals(&m, &k.limits, arm);
        let diff = base.iter().zip(&r).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(diff > 1e-5, "arm {arm}: the control turn changed the residuals by only {diff:e} m");
        // Started from any of these indistinguishable arms (its l, plane and
        // lower stop angle), the calibration rebuilds that arm.
        for (tilt, dl) in [(1e-2, 0.0), (0.0, 1e-3), (1e-2, 1e-3)] {
            let (m, lim) = through_same_elbows(&k, arm, tilt, dl);
            let c = calibrate_delta(&d.observations, &m, &lim).expect("calibrates");
            let off = [(c.model.a[arm] - m.a[arm]).norm(), (c.model.x[arm] - m.x[arm]).norm(), (c.model.y[arm] - m.y[arm]).norm(), (c.limits.max[arm] - lim.max[arm]).abs()];
            assert!(off.iter().all(|o| *o < 1e-9), "arm {arm}, tilt {tilt}, δl {dl}: rebuilt off by {off:?} (A m, x, y, upper stop rad)");
        }
    }
    // The cost to D_inv, all three arms changed alike.
    let poses = workspace_poses(&k.truth, &k.limits, &k.home, 300, 0);
    let changed = |tilt: f64, dl: f64| {
        let mut m = k.truth.clone();
        for arm in 0..DELTA_LEGS {
            let (mm, _) = through_same_elbows(&k, arm, tilt, dl);
            (m.a[arm], m.x[arm], m.y[arm], m.arm[arm]) = (mm.a[arm], mm.x[arm], mm.y[arm], mm.arm[arm]);
        }
        d_inv_error(&m, &k.truth, &poses).0
    };
    let l = k.truth.arm[0];
    for dl in [1e-4, 3e-4, 1e-3, 3e-3] {
        let e = changed(0.0, dl);
        println!("δl {:.1} mm: D_inv relative error {e:.3e} = {:.3} δl/l", dl * 1e3, e / (dl / l));
        // D_inv's rows scale as 1/l: the error is δl/l to first order.
        assert!((0.9..1.1).contains(&(e / (dl / l))), "δl {dl}: {e:e} against δl/l {:e}", dl / l);
    }
    for tilt in [1e-3, 3e-3, 1e-2, 3e-2] {
        let e = changed(tilt, 0.0);
        println!("tilt {:.0} mrad: D_inv relative error {e:.3e} = {:.4} tilt", tilt * 1e3, e / tilt);
        // Measured 0.031 per radian of tilt: 1 mrad costs 3e-5, 30x less
        // than the 0.3 mm of δl of the CAD.
        assert!(e / tilt < 0.05, "tilt {tilt}: {e:e}");
    }
}

/// D_inv of the calibrated model against the truth over 200 random
/// workspace poses per seed, 16 seeds (CAD errors 0.3 mm on l_i, 1 mrad on
/// the axes): its RMS relative error, and the same with l_i and the arm
/// planes given their true values (the part due to what the data identify).
/// Mutation: `arm_through_elbows` with its centre on the far side of the
/// chord (the sign test of `e` reversed) gives a relative error of 0.68:
/// fails.
#[test]
fn d_inv_of_the_calibrated_model() {
    let runs = monte_carlo(0..16);
    let (mut cal, mut ident, mut cad, mut pred) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (seed, (k, d, c, _)) in runs.iter().enumerate() {
        let poses = workspace_poses(&k.truth, &k.limits, &k.home, 200, seed as u64);
        cal.push(d_inv_error(&c.model, &k.truth, &poses).0);
        cad.push(d_inv_error(&k.cad, &k.truth, &poses).0);
        // The start with the true radius and plane of each arm (B_i still the CAD's).
        let mut start = k.cad.clone();
        (start.a, start.x, start.y, start.arm) = (k.truth.a, k.truth.x, k.truth.y, k.truth.arm);
        let true_zero = ArmLimits { min: k.limits.min, ..k.cad_limits };
        let c2 = calibrate_delta(&d.observations, &start, &true_zero).expect("calibrates");
        ident.push(d_inv_error(&c2.model, &k.truth, &poses).0);
        pred.push(((0..DELTA_LEGS).map(|i| ((k.truth.arm[i] - k.cad.arm[i]) / k.cad.arm[i]).powi(2)).sum::<f64>() / 3.0).sqrt());
    }
    let (cm, csd) = mean_sd(&cal);
    let (im, isd) = mean_sd(&ident);
    let (am, _) = mean_sd(&cad);
    let (pm, _) = mean_sd(&pred);
    println!("D_inv relative error (translation columns), 16 seeds: calibrated {cm:.3e} ± {csd:.1e} (max {:.3e}); CAD {am:.3e}; RMS δl/l of the CAD {pm:.3e}; with the true l_i and planes {im:.3e} ± {isd:.1e} (max {:.3e})", cal.iter().copied().fold(0.0, f64::max), ident.iter().copied().fold(0.0, f64::max));
    for (c, p) in cal.iter().zip(&pred) {
        // The calibrated model's error is the CAD's δl/l plus what the
        // identified numbers add (≤ 7.8e-5 here): over 80 seeds within
        // 8.1e-5 of δl/l.
        assert!((c - p).abs() < 2e-4, "calibrated {c:.3e} against δl/l {p:.3e}");
    }
    // Per data set 5.6e-5 ± 1.4e-5: the bound is mean + 4 sd.
    for &e in &ident {
        assert!(e < 1.2e-4, "with the true l_i and planes: {e:.3e}");
    }
    jointfree_figures::figure!("accuracy.calib.delta.d_inv_identified", im)
        .what("Delta: RMS relative error of D_inv (translation columns) of the calibrated model with the true l_i and arm planes, 200 workspace poses, 16 data sets")
        .unit("x")
        .at_most(1.2e-4, "per data set: mean + 4 sd of 16")
        .check();
    jointfree_figures::figure!("accuracy.calib.delta.d_inv", cm)
        .what("Delta: RMS relative error of D_inv (translation columns) of the calibrated model (CAD l_i: 0.3 mm 1σ, planes 1 mrad), 200 workspace poses, 16 data sets")
        .unit("x")
        .baseline("the CAD model", am)
        .at_most(pm + 2e-4, "the CAD's RMS δl/l over the seeds + 2e-4")
        .check();
}

/// Bad input: a NaN pose or covariance is refused naming the image; an
/// image labelled at the wrong stop of arm 0 (it is at the lower one) and
/// an image labelled at arm 1's lower stop while that arm is free are
/// dropped as outliers, and the estimates stay within their χ² bound.
/// Mutations: the covariance's finiteness check removed (`check_inputs`)
/// lets the NaN image through (it calibrates): fails; the pose's removed
/// gives CoplanarStop (a NaN out-of-plane spread): fails; the screening
/// against the start disabled (`if suspect...` false) ends on a singular
/// information (ArmDegenerate, arm 0): fails.
#[test]
fn bad_input_is_refused_or_flagged() {
    let k = case(3, &DeltaErrors::default());
    let d = k.data(&DeltaSynthSpec::vision_like(3));
    let mut nan = d.observations.clone();
    nan[5].fixed_from_mobile.translation.vector.y = f64::NAN;
    assert_eq!(calibrate_delta(&nan, &k.cad, &k.cad_limits).expect_err("NaN pose"), CalibError::NonFinite { image: 5, what: "pose" });
    let mut nan = d.observations.clone();
    nan[7].covariance = nan[7].covariance.map(|mut c| {
        c[(2, 2)] = f64::NAN;
        c
    });
    assert_eq!(calibrate_delta(&nan, &k.cad, &k.cad_limits).expect_err("NaN covariance"), CalibError::NonFinite { image: 7, what: "pose covariance" });
    assert!(calibrate_delta(&[], &k.cad, &k.cad_limits).is_err());

    let mut wrong = d.observations.clone();
    let swapped = (0..wrong.len()).find(|&j| wrong[j].stops == [Some(false), None, None]).expect("an image of arm 0 at its lower stop");
    wrong[swapped].stops[0] = Some(true);
    let free = (0..wrong.len()).find(|&j| wrong[j].stops == [Some(false), None, None] && j != swapped).map(|j| j + 9).expect("arm 0's lower stop images");
    assert_eq!(wrong[free].stops[1], None, "arm 1 free in image {free}");
    wrong[free].stops[1] = Some(false);
    let c = k.calibrate(&wrong);
    assert_eq!(c.arms[0].outliers, vec![swapped], "arm 0");
    assert_eq!(c.arms[1].outliers, vec![free], "arm 1");
    assert!(c.arms[2].outliers.is_empty());
    for a in &c.arms {
        let x = chi2(&k, a);
        assert!(x <= CHI2_7_999, "arm {}: χ² {x:.1} with the bad labels", a.arm);
    }
}

/// Correlated pose noise, as a camera gives it: depth (the camera's z, the
/// fixed frame's) 10 µm, lateral 3 µm, rotation 30 µrad, each lateral
/// translation correlated at 0.9 with the tilt about the other lateral axis.
/// The weights project this covariance on each forearm; over 16 seeds every
/// arm's error is within its 0.999 bound and the pooled χ² within its
/// band, at 10 µm and at 1 µm stops; at 10 µm stops the stop scatter
/// estimated beside the pose covariance is the truth's within 10 % (4 sd of
/// the pooled estimate; measured 9.65-10.28 µm over 4 sets of 16). At 1 µm
/// stops it reads about 3 µm: a per-arm component below its resolution
/// (its per-arm sd is ~30 µm² here) is truncated at 0, which biases the
/// pooled value up (with no stop scatter at all it reads 2.9 µm); the pose
/// noise then dominates and the ratio to the floor is printed, 7-11x.
/// Mutations: the pose covariance dropped from the weights (`pose_var` 0 in
/// `variances`) moves the pose noise into the scatter component: 13.07 µm:
/// fails; the covariance halved: an arm's 45.8 (bound 40.9): fails. (Its correlations
/// dropped, a diagonal covariance, passes: on these forearms they shift the
/// projected variances little.)
#[test]
fn correlated_pose_noise() {

    let mut c = nalgebra::Matrix6::zeros();
    let sd = [3e-6, 3e-6, 10e-6, 30e-6, 30e-6, 30e-6];
    for k in 0..6 {
        c[(k, k)] = sd[k] * sd[k];
    }
    // x with tilt about y, y with tilt about x (opposite sign), as PnP.
    c[(0, 4)] = 0.9 * sd[0] * sd[4];
    c[(4, 0)] = c[(0, 4)];
    c[(1, 3)] = -0.9 * sd[1] * sd[3];
    c[(3, 1)] = c[(1, 3)];
    for (repeat, label) in [(4e-5, "10 µm stops"), (4e-6, "1 µm stops")] {
        let (mut pooled, mut arms, mut en, mut ef, mut cn, mut cf, mut s2) = (0.0, 0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
        for seed in seeds() {
            let k = case(seed, &DeltaErrors::default());
            let d = k.data(&DeltaSynthSpec { pose_covariance: c, limit_repeatability: repeat, ..DeltaSynthSpec::vision_like(seed) });
            let noisy = k.calibrate(&d.observations);
            let floor = k.calibrate(&d.with_true_poses());
            for (a, f) in noisy.arms.iter().zip(&floor.arms) {
                let x = chi2(&k, a);
                assert!(x <= CHI2_7_999, "{label}, seed {seed}, arm {}: χ² {x:.1}", a.arm);
                pooled += x;
                arms += 1;
                en += elbow_rms(&error7(&k, a)).powi(2);
                ef += elbow_rms(&error7(&k, f)).powi(2);
                cn += (0..6).map(|j| a.covariance[(j, j)]).sum::<f64>();
                cf += (0..6).map(|j| f.covariance[(j, j)]).sum::<f64>();
                s2 += a.stop_scatter.powi(2);
            }
        }
        let (lo, hi) = pooled_band(arms, 19.0);
        println!(
            "correlated pose noise, {label}: pooled χ² {pooled:.1} (band {lo:.0}-{hi:.0}); elbow RMS {:.1} µm vs floor {:.1} µm: {:.2}x (covariances predict {:.2}x)",
            (en / arms as f64).sqrt() * 1e6,
            (ef / arms as f64).sqrt() * 1e6,
            (en / ef).sqrt(),
            (cn / cf).sqrt()
        );
        let scatter = (s2 / arms as f64).sqrt();
        let truth = repeat * k_arm();
        println!("  stop scatter estimated beside the pose covariance {:.2} µm (truth {:.2} µm)", scatter * 1e6, truth * 1e6);
        if repeat > 1e-5 {
            assert!((scatter / truth - 1.0).abs() < 0.1, "{label}: stop scatter {scatter:e} m against {truth:e} m");
        }
        assert!((lo..hi).contains(&pooled), "{label}: pooled χ² {pooled:.1}, band {lo:.0}-{hi:.0}");
    }
}
