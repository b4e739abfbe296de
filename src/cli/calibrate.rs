//! `jointfree calibrate`: an image folder in the data-set contract → vision
//! on every image (in parallel) → calibration → calib.toml, and a report.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use jointfree_calib::{calibrate, CalibError, CalibParams, Method, Observation, Start};
use jointfree_scene::dataset::{Dataset, Truth};
use rayon::prelude::*;
use serde_json::json;

/// Arguments of `jointfree calibrate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The data-set folder (holding dataset.toml and images/), or its
    /// dataset.toml. A Delta robot's (`mechanism = "delta"`) is calibrated
    /// joint-free from its stop images, starting from --start or DIR/cad.toml.
    pub(crate) dir: PathBuf,
    /// joint-free (eq. 30, no joint readings), joints (eq. 29, readings with
    /// unknown offsets), ikm (eq. 20, readings taken as exact) or
    /// differential (eq. 18-19: DIR is then a `jointfree servo --mcap` log,
    /// or a folder of them, whose commanded leg velocities are compared
    /// with the poses vision measured).
    #[arg(long, default_value = "joint-free")]
    pub(crate) method: String,
    /// Where to write the result (written atomically).
    #[arg(long, default_value = "calib.toml")]
    pub(crate) out: PathBuf,
    /// Print one JSON document on stdout instead of the report.
    #[arg(long)]
    pub(crate) json: bool,
    /// After calibrating, compare with the folder's truth.toml (synthetic
    /// sets only; the calibration itself never reads it).
    #[arg(long)]
    pub(crate) truth: bool,
    /// Huber loss threshold, in robust residual σ (e.g. 1.345); default: plain least squares.
    #[arg(long)]
    pub(crate) huber: Option<f64>,
    /// Ignore the pose covariances that vision reports (unit weights).
    #[arg(long)]
    pub(crate) no_covariances: bool,
    /// Start from the CAD model of this calibration file instead of the
    /// closed form. For a Delta: its CAD model (a Delta calib.toml; default
    /// DIR/cad.toml), which gives the arm lengths and the arm planes' tilt
    /// that the stop images do not identify.
    #[arg(long)]
    pub(crate) start: Option<PathBuf>,
    /// The CAD model (a calib.toml with a, b, q_min and q_max on every leg;
    /// default: --start's file). An image that vision alone refuses (a
    /// hidden marker, the pattern partly hidden or out of view), with every
    /// leg at a listed limit, is tried again with the pose the model's
    /// forward kinematics predicts for its leg states (millimetres off,
    /// much finer than a dot spacing), which tells apart the matches of the
    /// dots that remain. The calibration itself does not use it.
    #[arg(long)]
    pub(crate) nominal: Option<PathBuf>,
    /// The camera to use instead of dataset.toml's: a camera.toml written by
    /// `jointfree camera`; or `estimate`: the camera and the robot
    /// calibrated in one problem (joint-free, eye-to-hand), from
    /// dataset.toml's camera as a rough guess.
    #[arg(long)]
    pub(crate) camera: Option<PathBuf>,
}

/// An image's `fixed_from_mobile`, its covariance and reprojection RMS (px), or why not.
pub(crate) type PoseResult = Result<(nalgebra::Isometry3<f64>, nalgebra::Matrix6<f64>, f64), String>;

struct Posed {
    index: usize,
    pose: PoseResult,
}

/// A calibration that cannot be made: `doc` (with the rejected images
/// added) on stdout under `--json`, else the rejected images on stderr;
/// the error to return names the folder and `why`.
pub(crate) fn refused(json: bool, mut doc: serde_json::Value, rejected: &[(usize, String)], file: &dyn Fn(usize) -> String, dir: &std::path::Path, why: &str) -> anyhow::Error {
    if json {
        doc["images_rejected"] = rejected.iter().map(|(k, r)| json!({"file": file(*k), "reason": r})).collect();
        match serde_json::to_string_pretty(&doc) {
            Ok(text) => println!("{text}"),
            Err(e) => return anyhow::anyhow!("{}: cannot calibrate: {why}; nothing written (and no JSON: {e})", dir.display()),
        }
    } else {
        for (k, r) in rejected {
            eprintln!("rejected {}: {r}", file(*k));
        }
    }
    anyhow::anyhow!("{}: cannot calibrate: {why}; nothing written", dir.display())
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    // A Delta's data set (dataset.toml says `mechanism = "delta"`) has its
    // own calibration; a folder without dataset.toml is left to the
    // readers below, which say what is missing.
    let file = if args.dir.is_dir() { args.dir.join("dataset.toml") } else { args.dir.clone() };
    if file.is_file() && file.extension().is_some_and(|e| e == "toml") {
        let mechanism = jointfree_scene::dataset::dataset_mechanism(&args.dir).with_context(|| format!("loading data set {}", args.dir.display()))?;
        if mechanism == jointfree_scene::Mechanism::Delta {
            return super::calibrate_delta::run(&args, t0);
        }
    }
    if args.method == "differential" {
        return super::differential::run(&args.dir, &args.out, args.json, args.truth, args.start.as_deref());
    }
    let method: Method = args.method.parse()?;
    let mut ds = super::load_dataset(&args.dir)?;
    if args.camera.as_deref() == Some(std::path::Path::new("estimate")) {
        return run_joint(&args, &ds);
    }
    if let Some(p) = &args.camera {
        ds.camera = camera_file(p, &ds.camera)?;
    }
    if method != Method::JointFree && ds.images.iter().all(|i| i.joints.is_none()) {
        bail!("{}: method {method} needs joint readings (`joints` in [[image]]), and no image has them", args.dir.display());
    }
    let start = match &args.start {
        None => Start::ClosedForm,
        Some(p) => Start::Nominal(Box::new(jointfree_scene::dataset::Calibration::load(p).with_context(|| format!("loading start model {}", p.display()))?.model())),
    };

    let nominal_path = args.nominal.as_ref().or(args.start.as_ref());
    let nominal = match nominal_path {
        None => None,
        Some(p) => {
            let c = jointfree_scene::dataset::Calibration::load(p).with_context(|| format!("loading the CAD model {}", p.display()))?;
            let limits: Option<Vec<(f64, f64)>> = c.legs.iter().map(|l| l.q_min.zip(l.q_max)).collect();
            match limits {
                Some(l) => Some((c.model(), l)),
                None if args.nominal.is_some() => bail!("{}: the CAD model must give q_min and q_max on every leg, to predict the poses at the joint limits", p.display()),
                None => None,
            }
        }
    };

    // Vision on every image, in parallel.
    let params = jointfree_vision::VisionParams::default();
    let t_vision = Instant::now();
    let paths: Vec<PathBuf> = ds.images.iter().map(|e| ds.image_path(e)).collect();
    let mut posed: Vec<Posed> =
        pose_images(&paths, &ds.camera, &ds.pattern, ds.configuration, args.json).into_iter().enumerate().map(|(index, pose)| Posed { index, pose }).collect();
    // The refused images again, with the CAD model's prediction as the prior.
    let mut posed_with_model = 0usize;
    if let Some((model, limits)) = &nominal {
        let known: Vec<(usize, nalgebra::Isometry3<f64>)> = posed.iter().filter_map(|p| p.pose.as_ref().ok().map(|x| (p.index, x.0))).collect();
        let retried: Vec<(usize, PoseResult)> = posed
            .par_iter()
            .filter(|p| p.pose.is_err())
            .filter_map(|p| {
                let entry = &ds.images[p.index];
                let prior = predicted_pose(model, limits, entry, &ds.images, &known)?;
                let camera_from_pattern = ds.configuration.camera_from_pattern(&prior);
                let img = super::load_image(&ds.image_path(entry)).ok()?;
                let est = jointfree_vision::locate_pattern_with_prior(&img, &ds.camera, &ds.pattern, &camera_from_pattern, &params).ok()?;
                Some((p.index, to_posed(ds.configuration, est)))
            })
            .collect();
        for (index, pose) in retried {
            if pose.is_ok() {
                posed_with_model += 1;
                tracing::debug!("{}: posed with the CAD model's prediction", ds.images[index].file);
                posed[index].pose = pose;
            }
        }
    }
    let vision_ms = t_vision.elapsed().as_secs_f64() * 1e3;

    let mut rejected: Vec<(usize, String)> = Vec::new();
    let mut obs = Vec::new();
    let mut obs_image = Vec::new();
    for p in &posed {
        match &p.pose {
            Ok((pose, cov, _)) => {
                let e = &ds.images[p.index];
                let cov_ok = cov.iter().all(|v| v.is_finite());
                obs.push(Observation {
                    fixed_from_mobile: *pose,
                    covariance: (!args.no_covariances && cov_ok).then_some(*cov),
                    legs: e.legs,
                    joints: e.joints,
                });
                obs_image.push(p.index);
            }
            Err(reason) => rejected.push((p.index, reason.clone())),
        }
    }
    let file = |k: usize| ds.images[k].file.clone();
    let cparams = CalibParams { method, start, huber: args.huber, use_covariances: !args.no_covariances, ..CalibParams::default() };
    let cal = match calibrate(&obs, &cparams) {
        Ok(c) => c,
        Err(e) => {
            // Refuse, saying why, and which images were left out on the way.
            let why = refusal(&e, method, ds.images.len(), obs.len(), rejected.len());
            return Err(refused(args.json, json!({"method": method.as_str(), "error": why, "images_posed": obs.len()}), &rejected, &file, &args.dir, &why));
        }
    };
    let used: Vec<usize> = cal.images_used().iter().map(|&k| obs_image[k]).collect();
    let unused: Vec<usize> = obs_image.iter().copied().filter(|k| !used.contains(k)).collect();
    let contract = cal.to_contract(ds.configuration);
    contract.write(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    let total_ms = t0.elapsed().as_secs_f64() * 1e3;
    let outliers: Vec<(usize, usize, f64)> = cal.outliers().into_iter().map(|(k, leg, z)| (obs_image[k], leg, z)).collect();

    // Errors against truth.toml, only on request.
    let truth = if args.truth {
        let t = Truth::load(&ds.root).with_context(|| format!("--truth: loading {}", ds.root.join("truth.toml").display()))?;
        let mut legs = Vec::new();
        let (mut sa, mut sb) = (0.0, 0.0);
        for (l, tl) in cal.legs.iter().zip(&t.legs) {
            let ea = (l.a - nalgebra::Vector3::from(tl.a)).norm();
            let eb = (l.b - nalgebra::Vector3::from(tl.b)).norm();
            sa += ea * ea;
            sb += eb * eb;
            legs.push((ea, eb));
        }
        let mut pose_t = 0.0;
        let mut pose_r = 0.0;
        let mut n = 0usize;
        for p in &posed {
            if let (Ok((pose, _, _)), Some(ti)) = (&p.pose, t.image(&ds.images[p.index].file)) {
                let truth_fm = ds.configuration.fixed_from_mobile(&ti.camera_from_pattern());
                let (dt, dr) = jointfree_kinematics::se3::pose_distance(pose, &truth_fm);
                pose_t += dt * dt;
                pose_r += dr * dr;
                n += 1;
            }
        }
        let n = n.max(1) as f64;
        Some((legs, (sa / 6.0).sqrt(), (sb / 6.0).sqrt(), (pose_t / n).sqrt(), (pose_r / n).sqrt()))
    } else {
        None
    };

    if args.json {
        let v3 = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
        let legs: Vec<_> = cal
            .legs
            .iter()
            .map(|l| {
                json!({"a": v3(&l.a), "b": v3(&l.b), "sigma_a": v3(&l.sigma_a), "sigma_b": v3(&l.sigma_b),
                    "rms_residual": l.rms_residual, "q_min": l.q_min, "q_max": l.q_max, "q0": l.q0,
                    "condition_number": l.identifiability.condition_number, "iterations": l.iterations, "converged": l.converged})
            })
            .collect();
        let mut doc = json!({
            "method": method.as_str(),
            "images_used": used.len(),
            "images_rejected": rejected.iter().map(|(k, r)| json!({"file": file(*k), "reason": r})).collect::<Vec<_>>(),
            "images_unused": unused.iter().map(|&k| json!({"file": file(k), "reason": "no information for this method (legs free, or no joint readings)"})).collect::<Vec<_>>(),
            "outliers": outliers.iter().map(|(k, leg, z)| json!({"file": file(*k), "leg": leg, "normalized_residual": z})).collect::<Vec<_>>(),
            "legs": legs,
            "residual_unit": "m",
            "coupled": cal.coupled,
            "solve_ms": cal.solve_seconds * 1e3,
            "vision_ms": vision_ms,
            "images_posed_with_model": posed_with_model,
            "camera": args.camera.as_ref().map(|p| p.display().to_string()),
            "total_ms": total_ms,
            "out": args.out.display().to_string(),
        });
        if let Some((legs, ra, rb, pt, pr)) = &truth {
            doc["truth"] = json!({"a_error_rms": ra, "b_error_rms": rb, "pose_translation_error_rms": pt, "pose_rotation_error_rms": pr,
                "legs": legs.iter().map(|(a, b)| json!({"a_error": a, "b_error": b})).collect::<Vec<_>>()});
        }
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }

    println!("{} images in {}: {} posed, {} used by {method}, vision {:.0} ms", ds.images.len(), ds.root.display(), obs.len(), used.len(), vision_ms);
    if posed_with_model > 0 {
        println!("{posed_with_model} of them posed with the CAD model's predicted pose (vision alone refused them)");
    }
    println!("leg  A_i (fixed frame, mm)               ±1σ (µm)             B_i (mobile frame, mm)              ±1σ (µm)             rms (µm)  cond");
    for l in &cal.legs {
        let mm = |v: &nalgebra::Vector3<f64>| format!("{:9.4} {:9.4} {:9.4}", v.x * 1e3, v.y * 1e3, v.z * 1e3);
        let um = |v: &nalgebra::Vector3<f64>| format!("{:6.1} {:6.1} {:6.1}", v.x * 1e6, v.y * 1e6, v.z * 1e6);
        println!("{:3}  {}  {}  {}  {}  {:8.2}  {:5.1}", l.leg + 1, mm(&l.a), um(&l.sigma_a), mm(&l.b), um(&l.sigma_b), l.rms_residual * 1e6, l.identifiability.condition_number);
    }
    for l in &cal.legs {
        let mut extra = Vec::new();
        if let (Some(a), Some(b)) = (l.q_min, l.q_max) {
            extra.push(format!("q_min {:.4} mm, q_max {:.4} mm", a * 1e3, b * 1e3));
        }
        if let Some(q0) = l.q0 {
            extra.push(format!("q0 {:.4} mm ± {:.1} µm", q0 * 1e3, l.sigma_q0.unwrap_or(0.0) * 1e6));
        }
        let w = &l.identifiability.weak_directions[0];
        let comps: Vec<String> = w.components.iter().take(4).map(|(n, c)| format!("{c:+.2} {n}")).collect();
        println!("leg {}: {}; weakest direction (±{:.1} µm): {}", l.leg + 1, extra.join(", "), w.sigma * 1e6, comps.join(" "));
    }
    for (k, r) in &rejected {
        println!("rejected {}: {r}", file(*k));
    }
    for (k, leg, z) in &outliers {
        println!("outlier {} on leg {}: residual {z:+.1}σ", file(*k), leg + 1);
    }
    if !unused.is_empty() {
        println!("{} images carry no information for {method} (legs free, or no joint readings)", unused.len());
    }
    println!("solve {:.2} ms{}, total {:.0} ms; wrote {}", cal.solve_seconds * 1e3, if cal.coupled { " (coupled GLS)" } else { "" }, total_ms, args.out.display());
    if let Some((legs, ra, rb, pt, pr)) = truth {
        println!("against truth.toml: A_i error RMS {:.4} mm, B_i error RMS {:.4} mm; pose error RMS {:.4} mm, {:.4} mrad", ra * 1e3, rb * 1e3, pt * 1e3, pr * 1e3);
        for (i, (a, b)) in legs.iter().enumerate() {
            println!("  leg {}: |ΔA| {:.4} mm, |ΔB| {:.4} mm", i + 1, a * 1e3, b * 1e3);
        }
    }
    Ok(())
}

/// An image's pose from vision's estimate, in the sensor frames, with the
/// covariance over the fixed-frame error (δt, δθ) that the calibrations take.
fn to_posed(configuration: jointfree_scene::Configuration, est: jointfree_vision::PoseEstimate) -> PoseResult {
    let o = jointfree_rig::SensorPose::from_estimate(configuration, &est);
    let cov = o.covariance.ok_or_else(|| "no pose: vision gave no covariance".to_string())?;
    Ok((o.fixed_from_mobile, cov, est.reprojection_rms_px))
}

/// Vision on every image of `paths`, in parallel (a progress bar on stderr
/// unless `quiet`): per image its pose or why not, in the input's order.
/// Both mechanisms' calibrations pose their images here.
pub(crate) fn pose_images(
    paths: &[PathBuf],
    camera: &jointfree_scene::Camera,
    pattern: &jointfree_scene::Pattern,
    configuration: jointfree_scene::Configuration,
    quiet: bool,
) -> Vec<PoseResult> {
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(paths.len() as u64) };
    bar.set_style(ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} {elapsed_precise} {msg}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    bar.set_prefix("vision");
    let params = jointfree_vision::VisionParams::default();
    let posed = paths
        .par_iter()
        .map(|path| {
            let pose = super::load_image(path)
                .and_then(|img| jointfree_vision::locate_pattern(&img, camera, pattern, &params).map_err(|e| format!("no pose: {e}")))
                .and_then(|est| to_posed(configuration, est));
            bar.inc(1);
            pose
        })
        .collect();
    bar.finish_and_clear();
    posed
}

/// `--camera FILE`: the camera of a camera.toml, refused unless its image
/// size is the data set's (`current`).
pub(crate) fn camera_file(p: &std::path::Path, current: &jointfree_scene::Camera) -> Result<jointfree_scene::Camera> {
    let c = jointfree_scene::dataset::CameraCalibration::load(p).with_context(|| format!("--camera: loading {}", p.display()))?;
    if (c.camera.width, c.camera.height) != (current.width, current.height) {
        bail!("--camera {}: its camera is {}x{}, the data set's images are {}x{}", p.display(), c.camera.width, c.camera.height, current.width, current.height);
    }
    Ok(c.camera)
}

/// fixed_from_mobile that the CAD model's forward kinematics gives for an
/// image with every leg at a listed limit; the Newton iteration starts from
/// the posed image whose leg states differ least (the same assembly
/// branch). `None` for an image with a free leg, or when no image is posed.
fn predicted_pose(
    model: &jointfree_kinematics::GoughStewart,
    limits: &[(f64, f64)],
    entry: &jointfree_scene::dataset::ImageEntry,
    images: &[jointfree_scene::dataset::ImageEntry],
    known: &[(usize, nalgebra::Isometry3<f64>)],
) -> Option<nalgebra::Isometry3<f64>> {
    use jointfree_kinematics::limits::LegState;
    let q: Vec<f64> = entry
        .legs
        .iter()
        .zip(limits)
        .map(|(s, &(lo, hi))| match s {
            LegState::Min => Some(lo),
            LegState::Max => Some(hi),
            LegState::Free => None,
        })
        .collect::<Option<Vec<f64>>>()?;
    let differ = |k: usize| images[k].legs.iter().zip(&entry.legs).filter(|(a, b)| a != b).count();
    let (_, guess) = known.iter().min_by_key(|(k, _)| differ(*k))?;
    jointfree_kinematics::forward_kinematics(model, &q, guess, &jointfree_kinematics::FkOptions::default()).ok().map(|s| s.fixed_from_mobile)
}


/// Why what is left cannot identify the parameters, in the user's terms
/// (legs numbered from 1, as in the report).
fn refusal(e: &CalibError, method: Method, listed: usize, posed: usize, rejected: usize) -> String {
    let left = format!("{posed} of {listed} images posed, {rejected} rejected");
    match e {
        CalibError::TooFewObservations { leg, found, needed, .. } if method == Method::JointFree => format!(
            "too few poses at a joint limit: leg {} has {found} usable images with every leg at a limit, {method} needs at least {needed} ({left})",
            leg + 1
        ),
        CalibError::TooFewObservations { leg, found, needed, .. } => {
            format!("too few poses with joint readings: leg {} has {found} usable images, {method} needs at least {needed} ({left})", leg + 1)
        }
        CalibError::Degenerate { leg, condition } => format!(
            "degenerate poses: for leg {} the poses vary too little to determine A and B (condition number {condition:.2e}); take images at distinct joint-limit configurations ({left})",
            leg + 1
        ),
        CalibError::StartFailed { leg, reason } => {
            format!("too few or too similar poses: the closed-form start for leg {} failed ({reason}) ({left})", leg + 1)
        }
        other => format!("{other} ({left})"),
    }
}

/// `--camera estimate`: camera and robot in one problem (src/cli/joint.rs).
fn run_joint(args: &Args, ds: &Dataset) -> Result<()> {
    if args.method.parse::<Method>()? != Method::JointFree {
        bail!("--camera estimate calibrates joint-free only (got --method {})", args.method);
    }
    let j = match super::joint::calibrate_jointly(ds) {
        Ok(j) => j,
        Err(e) => {
            if args.json {
                println!("{}", serde_json::to_string_pretty(&json!({"method": "joint-free", "camera": "estimate", "error": e.to_string()}))?);
            }
            bail!("{}: cannot calibrate: {e}; nothing written", args.dir.display());
        }
    };
    j.calibration.write(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    let errors = |c: &jointfree_scene::dataset::Calibration, t: &Truth| {
        let (mut sa, mut sb) = (0.0, 0.0);
        for (l, tl) in c.legs.iter().zip(&t.legs) {
            sa += (nalgebra::Vector3::from(l.a) - nalgebra::Vector3::from(tl.a)).norm_squared();
            sb += (nalgebra::Vector3::from(l.b) - nalgebra::Vector3::from(tl.b)).norm_squared();
        }
        ((sa / 6.0).sqrt(), (sb / 6.0).sqrt())
    };
    let truth = if args.truth { Some(Truth::load(&ds.root).with_context(|| format!("--truth: loading {}", ds.root.join("truth.toml").display()))?) } else { None };
    let p = jointfree_vision::intrinsics::intrinsics_of(&j.camera);
    if args.json {
        let named = |v: &[f64; 9]| json!({"fx": v[0], "fy": v[1], "cx": v[2], "cy": v[3], "distortion": [v[4], v[5], v[6], v[7], v[8]]});
        let legs: Vec<_> = j.calibration.legs.iter().map(|l| json!({"a": l.a, "b": l.b, "sigma_a": l.sigma_a, "sigma_b": l.sigma_b, "q_min": l.q_min, "q_max": l.q_max, "rms_residual": l.rms_residual})).collect();
        let mut doc = json!({
            "method": "joint-free", "camera": "estimate", "estimated_camera": named(&p), "estimated_camera_sigma": named(&j.camera_sigma),
            "images_used": j.images_used, "legs": legs, "residual_unit": "m", "leg_chi2_per_constraint": j.leg_chi2_per_constraint,
            "out": args.out.display().to_string(),
        });
        if let Some(t) = &truth {
            let (a, b) = errors(&j.calibration, t);
            let (ta, tb) = errors(&j.two_step, t);
            doc["truth"] = json!({"a_error_rms": a, "b_error_rms": b, "two_step_a_error_rms": ta, "two_step_b_error_rms": tb});
        }
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    println!("camera and robot calibrated together from {} images of {}", j.images_used, ds.root.display());
    for (k, name) in jointfree_vision::INTRINSIC_NAMES.iter().enumerate() {
        println!("{name:4} {:12.6} ± {:.6}", p[k], j.camera_sigma[k]);
    }
    for (i, l) in j.calibration.legs.iter().enumerate() {
        let mm = |v: &[f64; 3]| format!("{:9.4} {:9.4} {:9.4}", v[0] * 1e3, v[1] * 1e3, v[2] * 1e3);
        println!("leg {}: A {} mm, B {} mm", i + 1, mm(&l.a), mm(&l.b));
    }
    if let Some(t) = &truth {
        let (a, b) = errors(&j.calibration, t);
        let (ta, tb) = errors(&j.two_step, t);
        println!("against truth.toml: A_i error RMS {:.4} mm, B_i {:.4} mm (camera first, then the robot: {:.4}, {:.4})", a * 1e3, b * 1e3, ta * 1e3, tb * 1e3);
    }
    println!("wrote {}", args.out.display());
    Ok(())
}
