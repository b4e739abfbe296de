//! `jointfree calibrate DIR` on a Delta robot's data set (dataset.toml with
//! `mechanism = "delta"`): vision on every image (the hexapod's path), one
//! `DeltaObservation` per image with an arm at a stop, the joint-free stop
//! calibration from the CAD model (`--start`, else DIR/cad.toml) →
//! calib.toml, and a report per arm; `--truth` compares what the images
//! identify with truth.toml.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use jointfree_calib::{CalibError, DeltaCalibration, JointFreeCalibration, StopImage};
use jointfree_kinematics::{ArmLimits, Delta, Isometry3, Vector3, DELTA_LEGS};
use jointfree_scene::dataset::{Dataset, CALIB_FORMAT};
use jointfree_scene::delta::{stops_of, DeltaCalibrationFile, DeltaLeg, DeltaTruth};
use jointfree_scene::Mechanism;
use nalgebra::SVector;
use serde_json::{json, Value};

use super::calibrate::{camera_file, pose_images, Args};

/// What a Delta's stop images do not identify, in the user's terms: why
/// the calibration needs the CAD model.
const WHY_CAD: &str = "a Delta's stop images identify only each arm's elbow at its two stops (E_i − R0 B_i) and its forearm length L_i; \
the arm lengths l_i and the tilt of each arm's plane about the chord between its stop elbows leave every stop image unchanged, so they come from the CAD model";

/// The start (CAD) model: `--start FILE`, else DIR/cad.toml, else a refusal
/// saying why it is needed. Returns the file read too.
fn start_model(args: &Args, root: &Path) -> Result<(PathBuf, Delta, ArmLimits)> {
    let path = match &args.start {
        Some(p) => p.clone(),
        None => {
            let cad = root.join("cad.toml");
            if !cad.exists() {
                bail!("{}: no cad.toml in the data set and no --start FILE: {WHY_CAD}; give it with --start FILE (a Delta calib.toml such as the cad.toml `jointfree dataset --scenario delta` writes)", root.display());
            }
            cad
        }
    };
    let file = DeltaCalibrationFile::load(&path).with_context(|| format!("loading the start (CAD) model {}", path.display()))?;
    let (model, limits) = file.model().with_context(|| format!("the start (CAD) model {}", path.display()))?;
    Ok((path, model, limits))
}

/// Why the images left cannot calibrate, in the user's terms (arms
/// numbered from 1, as in the report).
fn refusal(e: &CalibError, listed: usize, posed: usize, rejected: usize) -> String {
    let left = format!("{posed} of {listed} images posed, {rejected} rejected");
    match e {
        CalibError::TooFewAtStop { arm, stop, found, needed } => {
            format!("too few images at a stop: arm {} has {found} usable images at its {stop} stop, at least {needed} needed ({left})", arm + 1)
        }
        CalibError::CoplanarStop { arm, .. } => format!("arm {}: {}; take images at that stop with the other arms spread over their range ({left})", arm + 1, strip_arm(e)),
        CalibError::ArmDegenerate { arm, .. } | CalibError::ArmGeometry { arm, .. } => format!("arm {}: {} ({left})", arm + 1, strip_arm(e)),
        other => format!("{other} ({left})"),
    }
}

/// An arm error's message without its leading "arm N: " (counted from 0).
fn strip_arm(e: &CalibError) -> String {
    let s = e.to_string();
    match s.split_once(": ") {
        Some((head, rest)) if head.starts_with("arm ") => rest.to_string(),
        _ => s,
    }
}

/// The gauge-free numbers of arm `arm` (E^min − R0 B, E^max − R0 B, L):
/// of a model with stops `limits`.
fn gauge_free(model: &Delta, limits: &ArmLimits, r0: &nalgebra::UnitQuaternion<f64>, arm: usize) -> SVector<f64, 7> {
    let lo = model.elbow(arm, limits.min[arm]) - r0 * model.b[arm];
    let hi = model.elbow(arm, limits.max[arm]) - r0 * model.b[arm];
    SVector::<f64, 7>::from_iterator(lo.iter().chain(hi.iter()).copied().chain([model.forearm[arm]]))
}

/// The calibration against truth.toml.
struct TruthErrors {
    /// Per arm: the gauge-free error (7) and its χ² against the reported covariance.
    arms: Vec<(SVector<f64, 7>, f64)>,
    /// RMS over the 18 centre coordinates, and over the 3 L_i, metres.
    centre_rms: f64,
    forearm_rms: f64,
    /// D_inv's relative error (translation columns, ‖ΔD‖_F / ‖D‖_F) over
    /// the true poses of the images: RMS and largest, calibrated and CAD,
    /// and how many poses.
    d_inv: (f64, f64),
    d_inv_cad: (f64, f64),
    d_inv_poses: usize,
}

/// D_inv's relative error of `model` against `truth` over `poses` (RMS,
/// largest); poses where either has no D_inv are skipped.
fn d_inv_error(model: &Delta, truth: &Delta, poses: &[Isometry3<f64>]) -> (f64, f64, usize) {
    let rel: Vec<f64> = poses
        .iter()
        .filter_map(|p| {
            let dt = truth.d_inv(p).ok()?.fixed_columns::<3>(0).into_owned();
            let dm = model.d_inv(p).ok()?.fixed_columns::<3>(0).into_owned();
            Some((dm - dt).norm() / dt.norm())
        })
        .collect();
    let n = rel.len();
    let rms = if n == 0 { f64::NAN } else { (rel.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt() };
    (rms, rel.iter().copied().fold(0.0, f64::max), n)
}

fn truth_errors(ds: &Dataset<DELTA_LEGS>, cal: &DeltaCalibration, start: &Delta) -> Result<TruthErrors> {
    let file = ds.root.join("truth.toml");
    let t = DeltaTruth::load(&ds.root).with_context(|| format!("--truth: loading {}", file.display()))?;
    let (truth, limits) = t.model().with_context(|| format!("--truth: {}", file.display()))?;
    let poses: Vec<Isometry3<f64>> = t.images.iter().map(|i| ds.configuration.fixed_from_mobile(&i.camera_from_pattern())).collect();
    // The nacelle only translates: every true pose has the same rotation.
    let r0 = poses.first().map(|p| p.rotation).with_context(|| format!("--truth: {} lists no image", file.display()))?;
    let mut arms = Vec::new();
    let (mut sc, mut sl) = (0.0, 0.0);
    for a in &cal.arms {
        let i = a.arm;
        let est_lo = a.lower.elbow - r0 * start.b[i];
        let est_hi = a.upper.elbow - r0 * start.b[i];
        let est = SVector::<f64, 7>::from_iterator(est_lo.iter().chain(est_hi.iter()).copied().chain([a.forearm]));
        let e = est - gauge_free(&truth, &limits, &r0, i);
        let chi2 = a.covariance.try_inverse().map_or(f64::NAN, |ci| (e.transpose() * ci * e)[0]);
        sc += e.fixed_rows::<6>(0).norm_squared();
        sl += e[6] * e[6];
        arms.push((e, chi2));
    }
    let n = cal.arms.len().max(1) as f64;
    let (rms, max, count) = d_inv_error(&cal.model, &truth, &poses);
    let (crms, cmax, _) = d_inv_error(start, &truth, &poses);
    Ok(TruthErrors { arms, centre_rms: (sc / (6.0 * n)).sqrt(), forearm_rms: (sl / n).sqrt(), d_inv: (rms, max), d_inv_cad: (crms, cmax), d_inv_poses: count })
}

/// calib.toml of the calibration: per arm the calibrated model and what the images identified.
fn contract(cal: &DeltaCalibration, configuration: jointfree_scene::Configuration) -> DeltaCalibrationFile {
    let v = |x: &Vector3<f64>| [x.x, x.y, x.z];
    DeltaCalibrationFile {
        format: CALIB_FORMAT.into(),
        mechanism: Mechanism::Delta,
        method: "joint-free".into(),
        configuration,
        residual_unit: Some("m".into()),
        legs: cal
            .arms
            .iter()
            .map(|a| DeltaLeg {
                elbow_min: Some(v(&a.lower.elbow)),
                elbow_max: Some(v(&a.upper.elbow)),
                sigma_elbow_min: Some(v(&a.lower.sigma)),
                sigma_elbow_max: Some(v(&a.upper.sigma)),
                sigma_forearm: Some(a.sigma_forearm),
                condition_number: Some(a.condition_number),
                rms_residual: Some(a.rms_residual),
                ..DeltaLeg::of(&cal.model, &cal.limits, a.arm)
            })
            .collect(),
    }
}

pub fn run(args: &Args, t0: Instant) -> Result<()> {
    if args.method != "joint-free" {
        bail!(
            "{}: a Delta data set calibrates joint-free only (--method joint-free, from the stop images); --method {} is for Gough-Stewart platforms",
            args.dir.display(),
            args.method
        );
    }
    for (flag, given) in [("--huber", args.huber.is_some()), ("--nominal", args.nominal.is_some())] {
        if given {
            bail!("{}: {flag} is for Gough-Stewart data sets; a Delta's calibration has no such option", args.dir.display());
        }
    }
    let mut ds = super::load_dataset_of::<DELTA_LEGS>(&args.dir)?;
    match args.camera.as_deref() {
        Some(p) if p == Path::new("estimate") => bail!("{}: --camera estimate is for Gough-Stewart data sets; calibrate the camera first (`jointfree camera`) and pass its camera.toml", args.dir.display()),
        Some(p) => ds.camera = camera_file(p, &ds.camera)?,
        None => {}
    }
    let (start_path, start, start_limits) = start_model(args, &ds.root)?;

    let t_vision = Instant::now();
    let paths: Vec<PathBuf> = ds.images.iter().map(|e| ds.image_path(e)).collect();
    let posed = pose_images(&paths, &ds.camera, &ds.pattern, ds.configuration, args.json);
    let vision_ms = t_vision.elapsed().as_secs_f64() * 1e3;

    let file = |k: usize| ds.images[k].file.clone();
    let (mut obs, mut obs_image, mut rejected, mut unused) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, p) in posed.iter().enumerate() {
        let stops = stops_of(&ds.images[k].legs);
        match p {
            Err(reason) => rejected.push((k, reason.clone())),
            // An image with every arm free constrains no elbow.
            Ok(_) if stops.iter().all(Option::is_none) => unused.push(k),
            Ok((pose, cov, _)) => {
                let cov_ok = cov.iter().all(|v| v.is_finite());
                obs.push(StopImage { fixed_from_mobile: *pose, covariance: (!args.no_covariances && cov_ok).then_some(*cov), stops });
                obs_image.push(k);
            }
        }
    }
    let t_solve = Instant::now();
    // Through the mechanisms' one calibration trait (calib/src/mechanism.rs).
    let cal = match Delta::calibrate_joint_free(&obs, Some((&start, &start_limits))) {
        Ok(r) => r.report,
        Err(e) => {
            let why = refusal(&e, ds.images.len(), obs.len() + unused.len(), rejected.len());
            let doc = json!({"mechanism": "delta", "method": "joint-free", "error": why, "images_posed": obs.len() + unused.len()});
            return Err(super::calibrate::refused(args.json, doc, &rejected, &file, &args.dir, &why));
        }
    };
    let solve_ms = t_solve.elapsed().as_secs_f64() * 1e3;
    contract(&cal, ds.configuration).write(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    let truth = if args.truth { Some(truth_errors(&ds, &cal, &start)?) } else { None };
    let total_ms = t0.elapsed().as_secs_f64() * 1e3;
    // Indices into the observations → the data set's images.
    let files = |v: &[usize]| v.iter().map(|&j| file(obs_image[j])).collect::<Vec<_>>();
    let used: std::collections::BTreeSet<usize> = cal.arms.iter().flat_map(|a| a.lower.images.iter().chain(&a.upper.images).copied()).collect();

    if args.json {
        let v3 = |v: &Vector3<f64>| [v.x, v.y, v.z];
        let legs: Vec<Value> = cal
            .arms
            .iter()
            .map(|a| {
                let i = a.arm;
                json!({
                    "arm": i, "a": v3(&cal.model.a[i]), "x": v3(&cal.model.x[i]), "y": v3(&cal.model.y[i]), "b": v3(&cal.model.b[i]),
                    "arm_length": cal.model.arm[i], "forearm": a.forearm, "sigma_forearm": a.sigma_forearm,
                    "q_min": cal.limits.min[i], "q_max": cal.limits.max[i],
                    "elbow_min": v3(&a.lower.elbow), "elbow_max": v3(&a.upper.elbow), "sigma_elbow_min": v3(&a.lower.sigma), "sigma_elbow_max": v3(&a.upper.sigma),
                    "centre_min": v3(&a.lower.centre), "centre_max": v3(&a.upper.centre),
                    "condition_number": a.condition_number, "weakest_sigma": a.weakest_sigma, "weakest_direction": a.weakest_direction.as_slice(),
                    "rms_residual": a.rms_residual, "stop_scatter": a.stop_scatter, "chi2": a.chi2, "dof": a.dof, "iterations": a.iterations,
                    "images_min": a.lower.images.len(), "images_max": a.upper.images.len(), "outliers": files(&a.outliers),
                })
            })
            .collect();
        let mut doc = json!({
            "mechanism": "delta",
            "method": "joint-free",
            "images_used": used.len(),
            "images_rejected": rejected.iter().map(|(k, r)| json!({"file": file(*k), "reason": r})).collect::<Vec<_>>(),
            "images_unused": unused.iter().map(|&k| json!({"file": file(k), "reason": "no arm at a stop"})).collect::<Vec<_>>(),
            "outliers": cal.arms.iter().flat_map(|a| a.outliers.iter().map(move |&j| (a.arm, j))).map(|(arm, j)| json!({"file": file(obs_image[j]), "arm": arm})).collect::<Vec<_>>(),
            "legs": legs,
            "residual_unit": "m",
            "start": start_path.display().to_string(),
            "camera": args.camera.as_ref().map(|p| p.display().to_string()),
            "solve_ms": solve_ms,
            "vision_ms": vision_ms,
            "total_ms": total_ms,
            "out": args.out.display().to_string(),
        });
        if let Some(t) = &truth {
            let v = |e: &SVector<f64, 7>, o: usize| [e[o], e[o + 1], e[o + 2]];
            doc["truth"] = json!({
                "centre_error_rms": t.centre_rms, "forearm_error_rms": t.forearm_rms,
                "d_inv_relative_error_rms": t.d_inv.0, "d_inv_relative_error_max": t.d_inv.1,
                "cad_d_inv_relative_error_rms": t.d_inv_cad.0, "cad_d_inv_relative_error_max": t.d_inv_cad.1, "d_inv_poses": t.d_inv_poses,
                "legs": t.arms.iter().map(|(e, chi2)| json!({"centre_min_error": v(e, 0), "centre_max_error": v(e, 3), "forearm_error": e[6], "chi2": chi2})).collect::<Vec<_>>(),
            });
        }
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }

    println!(
        "{} images in {} (Delta): {} posed, {} used (an arm at a stop), vision {:.0} ms; start model {}",
        ds.images.len(),
        ds.root.display(),
        obs.len() + unused.len(),
        used.len(),
        vision_ms,
        start_path.display()
    );
    println!("arm  cond     weakest 1σ (µm)  L_i (mm)     ±1σ (µm)  rms (µm)  scatter (µm)  images lower/upper  outliers");
    for a in &cal.arms {
        println!(
            "{:3}  {:7.1}  {:15.2}  {:10.4}  {:9.2}  {:8.2}  {:12.2}  {:8}/{:<8}  {}",
            a.arm + 1,
            a.condition_number,
            a.weakest_sigma * 1e6,
            a.forearm * 1e3,
            a.sigma_forearm * 1e6,
            a.rms_residual * 1e6,
            a.stop_scatter * 1e6,
            a.lower.images.len(),
            a.upper.images.len(),
            a.outliers.len()
        );
    }
    for a in &cal.arms {
        let mm = |v: &Vector3<f64>| format!("{:9.4} {:9.4} {:9.4}", v.x * 1e3, v.y * 1e3, v.z * 1e3);
        let um = |v: &Vector3<f64>| format!("{:5.1} {:5.1} {:5.1}", v.x * 1e6, v.y * 1e6, v.z * 1e6);
        println!(
            "arm {}: elbow at the lower stop {} mm ± {} µm, upper {} mm ± {} µm; upper stop at {:.5} rad",
            a.arm + 1,
            mm(&a.lower.elbow),
            um(&a.lower.sigma),
            mm(&a.upper.elbow),
            um(&a.upper.sigma),
            cal.limits.max[a.arm]
        );
    }
    for (k, r) in &rejected {
        println!("rejected {}: {r}", file(*k));
    }
    for a in &cal.arms {
        for f in files(&a.outliers) {
            println!("outlier {f} on arm {}", a.arm + 1);
        }
    }
    if !unused.is_empty() {
        println!("{} images have no arm at a stop: not used", unused.len());
    }
    println!("the arm lengths l_i and the arm planes' tilt are the start model's: {WHY_CAD}");
    println!("solve {solve_ms:.2} ms, total {total_ms:.0} ms; wrote {}", args.out.display());
    if let Some(t) = truth {
        println!(
            "against truth.toml: stop centres E − R0 B error RMS {:.2} µm, L_i error RMS {:.2} µm; D_inv relative error over the {} true image poses RMS {:.3e} (max {:.3e}), the start model's {:.3e}",
            t.centre_rms * 1e6,
            t.forearm_rms * 1e6,
            t.d_inv_poses,
            t.d_inv.0,
            t.d_inv.1,
            t.d_inv_cad.0
        );
        for (i, (e, chi2)) in t.arms.iter().enumerate() {
            println!(
                "  arm {}: |Δcentre| lower {:.2} µm, upper {:.2} µm, ΔL {:+.2} µm, χ² {chi2:.1} (7 unknowns)",
                i + 1,
                e.fixed_rows::<3>(0).norm() * 1e6,
                e.fixed_rows::<3>(3).norm() * 1e6,
                e[6] * 1e6
            );
        }
    }
    Ok(())
}
