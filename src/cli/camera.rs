//! `jointfree camera`: the camera's intrinsics and distortion from the
//! images of a data-set folder themselves (every usable image, in
//! parallel), starting from dataset.toml's `[camera]` as a rough guess →
//! camera.toml (`[camera]`, `[camera_sigma]`, residuals, images left out).
//!
//! Two passes: vision through the guess (pose checks relaxed, since the
//! guess's distortion is wrong), a bundle adjustment
//! (`jointfree_vision::estimate_intrinsics`), then vision again through
//! that camera with the usual checks (its outlier and area tests now mean
//! what they say) and the bundle adjustment again from it.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use jointfree_scene::dataset::{CameraCalibration, CameraSigma, Dataset};
use jointfree_scene::Camera;
use jointfree_vision::intrinsics::MIN_VIEW_DOTS;
use jointfree_vision::{estimate_intrinsics, IntrinsicsEstimate, IntrinsicsParams, IntrinsicsView, VisionParams, INTRINSIC_NAMES};
use rayon::prelude::*;
use serde_json::json;

/// Arguments of `jointfree camera`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The data-set folder (holding dataset.toml and images/), or its dataset.toml.
    dir: PathBuf,
    /// Where to write the camera calibration (atomically; nothing on failure).
    #[arg(long, default_value = "camera.toml")]
    out: PathBuf,
    /// Print one JSON document on stdout instead of the report.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    flags: Flags,
}

/// Which intrinsics are held at dataset.toml's values.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Flags {
    /// Hold k3 (the r⁶ radial term) at dataset.toml's value.
    #[arg(long)]
    pub fix_k3: bool,
    /// Hold k2 (the r⁴ radial term) at dataset.toml's value.
    #[arg(long)]
    pub fix_k2: bool,
    /// Hold the tangential terms p1 p2 at dataset.toml's values.
    #[arg(long)]
    pub fix_tangential: bool,
    /// Hold the principal point cx cy at dataset.toml's values.
    #[arg(long)]
    pub fix_principal_point: bool,
    /// The fewest usable images (each with 6 or more identified dots).
    #[arg(long, default_value_t = 8)]
    pub min_images: usize,
}

impl Flags {
    pub fn params(&self) -> IntrinsicsParams {
        let mut p = IntrinsicsParams { min_images: self.min_images, ..IntrinsicsParams::default() };
        p.fixed[8] = self.fix_k3;
        p.fixed[5] = self.fix_k2;
        p.fixed[6] = self.fix_tangential;
        p.fixed[7] = self.fix_tangential;
        p.fixed[2] = self.fix_principal_point;
        p.fixed[3] = self.fix_principal_point;
        p
    }
}

/// The estimate and what it came from.
#[derive(Debug)]
pub struct CameraFit {
    pub estimate: IntrinsicsEstimate,
    /// The image index (in dataset.toml's order) of each view of the estimate.
    pub used: Vec<usize>,
    /// Images left out, with why.
    pub left_out: Vec<(usize, String)>,
    pub fixed: Vec<&'static str>,
    /// The views the estimate was fitted to, their poses the estimate's.
    pub views: Vec<IntrinsicsView>,
}

/// A refusal: why, and the images left out on the way.
#[derive(Debug)]
pub struct CameraRefusal {
    pub why: String,
    pub left_out: Vec<(usize, String)>,
}

/// Images left out: (index in dataset.toml, why).
type LeftOut = Vec<(usize, String)>;

/// Vision on every image through `camera`: the views with enough dots, and
/// the images left out with why.
fn views(ds: &Dataset, camera: &Camera, params: &VisionParams) -> (Vec<(usize, IntrinsicsView)>, LeftOut) {
    let results: Vec<(usize, Result<IntrinsicsView, String>)> = ds
        .images
        .par_iter()
        .enumerate()
        .map(|(k, entry)| {
            let r = super::load_image(&ds.image_path(entry)).and_then(|img| {
                let est = jointfree_vision::locate_pattern(&img, camera, &ds.pattern, params).map_err(|e| format!("no pose: {e}"))?;
                if est.dots.len() < MIN_VIEW_DOTS {
                    return Err(format!("only {} dots identified and kept, a camera calibration needs {MIN_VIEW_DOTS} per image", est.dots.len()));
                }
                Ok(IntrinsicsView { dots: est.dots, camera_from_pattern: est.camera_from_pattern })
            });
            (k, r)
        })
        .collect();
    let mut ok = Vec::new();
    let mut left = Vec::new();
    for (k, r) in results {
        match r {
            Ok(v) => ok.push((k, v)),
            Err(e) => left.push((k, e)),
        }
    }
    (ok, left)
}

/// The camera of `ds` estimated from its own images, from its `[camera]`.
pub fn fit_camera(ds: &Dataset, flags: &Flags) -> Result<CameraFit, CameraRefusal> {
    let params = flags.params();
    let guess = ds.camera;
    let fixed: Vec<&'static str> = (0..9).filter(|&k| params.fixed[k]).map(|k| INTRINSIC_NAMES[k]).collect();
    // Pass 1: through the guess. Its distortion is wrong by up to a pixel at
    // the image's edge, which a pose partly absorbs: the pose's RMS and
    // outlier limits are relaxed so that its dots are not refused for it.
    let mut relaxed = VisionParams::default();
    relaxed.pose.max_rms_px = 3.0;
    relaxed.pose.outlier_px = 2.0;
    let refuse = |why: String, left: &[(usize, String)]| CameraRefusal { why, left_out: left.to_vec() };
    if ds.images.len() < params.min_images {
        return Err(refuse(format!("too few images: the data set lists {}, a camera calibration needs at least {} (each with {MIN_VIEW_DOTS} or more identified dots)", ds.images.len(), params.min_images), &[]));
    }
    let run = |camera: &Camera, vp: &VisionParams, start: &Camera| -> Result<(IntrinsicsEstimate, Vec<usize>, LeftOut, Vec<IntrinsicsView>), CameraRefusal> {
        let (v, left) = views(ds, camera, vp);
        if v.len() < params.min_images {
            let mut why = format!("too few usable images: {} of {} usable, a camera calibration needs at least {} (each with {MIN_VIEW_DOTS} or more identified dots)", v.len(), ds.images.len(), params.min_images);
            if let Some((reason, n)) = commonest(&left) {
                why += &format!("; the commonest refusal ({n} images): {reason}");
            }
            if camera == &guess && v.len() * 2 < ds.images.len() {
                why += &format!(
                    "; through dataset.toml's camera (fx {:.1}, fy {:.1}, cx {:.1}, cy {:.1}), the starting guess, most images were refused: the guess is too far off (identification checks the dots' sizes through it, so its focal length must be within about 30 %; correct dataset.toml's [camera])",
                    guess.fx, guess.fy, guess.cx, guess.cy
                );
            }
            return Err(refuse(why, &left));
        }
        let used: Vec<usize> = v.iter().map(|(k, _)| *k).collect();
        let views: Vec<IntrinsicsView> = v.into_iter().map(|(_, v)| v).collect();
        let mut views = views;
        let est = estimate_intrinsics(&views, &ds.pattern, start, &params).map_err(|e| refuse(e.to_string(), &left))?;
        for (v, p) in views.iter_mut().zip(&est.poses) {
            v.camera_from_pattern = *p;
        }
        Ok((est, used, left, views))
    };
    let (first, _, _, _) = run(&guess, &relaxed, &guess)?;
    // Pass 2: vision through the estimate, with the usual checks.
    let (estimate, used, left_out, views) = run(&first.camera, &VisionParams::default(), &first.camera)?;
    Ok(CameraFit { estimate, used, left_out, fixed, views })
}

/// The reason most images were left out for (numbers aside), with one
/// example of it and how many share it.
fn commonest(left: &[(usize, String)]) -> Option<(String, usize)> {
    let key = |r: &str| r.chars().map(|c| if c.is_ascii_digit() || c == '.' { '#' } else { c }).collect::<String>();
    let mut counts: std::collections::BTreeMap<String, (usize, String)> = std::collections::BTreeMap::new();
    for (_, r) in left {
        let e = counts.entry(key(r)).or_insert((0, r.clone()));
        e.0 += 1;
    }
    counts.into_values().max_by_key(|(n, _)| *n).map(|(n, r)| (r, n))
}

/// The contract's camera.toml of a fit.
pub fn contract(ds: &Dataset, fit: &CameraFit) -> CameraCalibration {
    // (`format` first: the scene crate writes it ahead of the extra keys.)
    let e = &fit.estimate;
    let s = e.sigma;
    let sigma = CameraSigma { fx: s[0], fy: s[1], cx: s[2], cy: s[3], distortion: [s[4], s[5], s[6], s[7], s[8]] };
    let mut extra = toml::Table::new();
    let f = toml::Value::Float;
    extra.insert("fixed".into(), toml::Value::Array(fit.fixed.iter().map(|n| toml::Value::String(n.to_string())).collect()));
    extra.insert("rms_px".into(), f(e.rms_px));
    extra.insert("sigma_scale".into(), f(e.sigma_scale));
    extra.insert("condition_number".into(), f(e.condition_number));
    extra.insert("iterations".into(), toml::Value::Integer(e.iterations as i64));
    extra.insert("images_used".into(), toml::Value::Integer(fit.used.len() as i64));
    let images = fit
        .used
        .iter()
        .zip(&e.image_rms_px)
        .map(|(&k, &rms)| {
            let mut t = toml::Table::new();
            t.insert("file".into(), toml::Value::String(ds.images[k].file.clone()));
            t.insert("rms_px".into(), f(rms));
            toml::Value::Table(t)
        })
        .collect();
    extra.insert("image".into(), toml::Value::Array(images));
    let left = fit
        .left_out
        .iter()
        .map(|(k, why)| {
            let mut t = toml::Table::new();
            t.insert("file".into(), toml::Value::String(ds.images[*k].file.clone()));
            t.insert("reason".into(), toml::Value::String(why.clone()));
            toml::Value::Table(t)
        })
        .collect();
    extra.insert("left_out".into(), toml::Value::Array(left));
    CameraCalibration { camera: e.camera, sigma: Some(sigma), extra }
}

pub fn run(args: Args) -> Result<()> {
    let ds = super::load_dataset(&args.dir)?;
    let file = |k: usize| ds.images[k].file.clone();
    let fit = match fit_camera(&ds, &args.flags) {
        Ok(f) => f,
        Err(r) => {
            if args.json {
                let doc = json!({"error": r.why, "images_left_out": r.left_out.iter().map(|(k, w)| json!({"file": file(*k), "reason": w})).collect::<Vec<_>>()});
                println!("{}", serde_json::to_string_pretty(&doc)?);
            } else {
                for (k, w) in &r.left_out {
                    eprintln!("left out {}: {w}", file(*k));
                }
            }
            bail!("{}: cannot calibrate the camera: {}; nothing written", args.dir.display(), r.why);
        }
    };
    let c = contract(&ds, &fit);
    c.write(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    let e = &fit.estimate;
    if args.json {
        let p = jointfree_vision::intrinsics::intrinsics_of(&e.camera);
        let named = |v: &[f64; 9]| {
            json!({"fx": v[0], "fy": v[1], "cx": v[2], "cy": v[3], "distortion": [v[4], v[5], v[6], v[7], v[8]]})
        };
        let mut cam = named(&p);
        cam["width"] = json!(e.camera.width);
        cam["height"] = json!(e.camera.height);
        let doc = json!({
            "camera": cam,
            "camera_sigma": named(&e.sigma),
            "fixed": fit.fixed,
            "rms_px": e.rms_px,
            "sigma_scale": e.sigma_scale,
            "condition_number": e.condition_number,
            "iterations": e.iterations,
            "images_used": fit.used.len(),
            "images": fit.used.iter().zip(&e.image_rms_px).map(|(&k, r)| json!({"file": file(k), "rms_px": r})).collect::<Vec<_>>(),
            "images_left_out": fit.left_out.iter().map(|(k, w)| json!({"file": file(*k), "reason": w})).collect::<Vec<_>>(),
            "out": args.out.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    let p = jointfree_vision::intrinsics::intrinsics_of(&e.camera);
    let g = jointfree_vision::intrinsics::intrinsics_of(&ds.camera);
    println!("{} images in {}: {} used, {} left out", ds.images.len(), ds.root.display(), fit.used.len(), fit.left_out.len());
    println!("key   estimate       ±1σ          dataset.toml");
    for k in 0..9 {
        let held = if fit.fixed.contains(&INTRINSIC_NAMES[k]) { "  (held)" } else { "" };
        println!("{:4} {:12.6} {:12.6} {:12.6}{held}", INTRINSIC_NAMES[k], p[k], e.sigma[k], g[k]);
    }
    println!("residual RMS {:.4} px, σ scale sqrt(χ²/dof) {:.3}, condition number {:.3e}, {} iterations", e.rms_px, e.sigma_scale, e.condition_number, e.iterations);
    for (k, w) in &fit.left_out {
        println!("left out {}: {w}", file(*k));
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

