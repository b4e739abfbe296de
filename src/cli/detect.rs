//! `jointfree detect`: finds the pattern in images and prints its pose.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use jointfree_scene::dataset::Dataset;
use jointfree_scene::GrayImage;
use jointfree_vision::overlay::draw_overlay;
use jointfree_vision::{detect_dots, locate_pattern, DotParams, PoseEstimate, VisionParams};
use serde_json::{json, Value};

/// Arguments of `jointfree detect`.
///
/// Finds the dot pattern of a data set in one image or in every image of
/// the data set, and prints each pose `camera_from_pattern` (translation in
/// metres, rotation vector in radians) with its 6x6 covariance (translation
/// then rotation), the dots found and identified and the reprojection RMS.
/// An image without a pose says why. Works on any folder in the contract
/// (`shared/formats.md`), whichever program wrote it.
///
/// Examples:
///   jointfree detect DIR --dataset DIR/dataset.toml --json
///   jointfree detect DIR/images/limits_07.png --dataset DIR --overlay check.png
#[derive(Debug, clap::Args)]
pub struct Args {
    /// One image, or a folder: the data set's folder (or its images/
    /// folder) runs every image of dataset.toml in its order.
    input: PathBuf,
    /// The data set's dataset.toml (or the folder that holds it): camera and pattern.
    #[arg(long)]
    dataset: PathBuf,
    /// Print one JSON document (an array, one object per image) on stdout.
    #[arg(long)]
    json: bool,
    /// Write the inspection overlay (dots found, ids, reprojected model,
    /// axes): a PNG file for one image, a folder (NAME-overlay.png) for many.
    #[arg(long)]
    overlay: Option<PathBuf>,
}

struct Job {
    /// As the data set names it (or as given).
    file: String,
    path: PathBuf,
}

fn jobs(args: &Args, ds: &Dataset) -> Result<Vec<Job>> {
    let input = &args.input;
    if input.is_dir() {
        let canon = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
        let dir = canon(input);
        let root = canon(&ds.root);
        if dir != root && dir != root.join("images") {
            bail!("{} is a folder but not the data set's ({}) nor its images/ folder", input.display(), ds.root.display());
        }
        if ds.images.is_empty() {
            bail!("{} lists no [[image]]", ds.root.join("dataset.toml").display());
        }
        Ok(ds.images.iter().map(|e| Job { file: e.file.clone(), path: ds.image_path(e) }).collect())
    } else if input.is_file() {
        let canon = input.canonicalize().unwrap_or_else(|_| input.clone());
        let root = ds.root.canonicalize().unwrap_or_else(|_| ds.root.clone());
        let file = canon.strip_prefix(&root).map(|p| p.to_string_lossy().into_owned()).unwrap_or_else(|_| input.to_string_lossy().into_owned());
        Ok(vec![Job { file, path: input.clone() }])
    } else {
        bail!("{}: no such image or folder", input.display())
    }
}

fn finite_or_null(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

fn summary(file: &str, est: &PoseEstimate) -> Value {
    let t = est.translation();
    let r = est.rotation_vector();
    let cov: Vec<Vec<Value>> = (0..6).map(|i| (0..6).map(|j| finite_or_null(est.covariance_tvec_rvec[(i, j)])).collect()).collect();
    json!({
        "file": file,
        "ok": true,
        "translation": [t.x, t.y, t.z],
        "rotation": [r.x, r.y, r.z],
        "dots_found": est.dots_found,
        "dots_identified": est.dots_identified,
        "reprojection_rms_px": finite_or_null(est.reprojection_rms_px),
        "covariance": cov,
        "ids": est.dots.iter().map(|d| d.id).collect::<Vec<_>>(),
        "mode": format!("{:?}", est.mode).to_lowercase(),
        "psf_sigma_px": psf_sigma(est).map_or(Value::Null, |s| json!(s)),
    })
}

/// The median σ of the point-spread function the dots' blurred-edge fits
/// found (px; `None` on sharp images): how far the camera is out of focus.
fn psf_sigma(est: &PoseEstimate) -> Option<f64> {
    let mut s: Vec<f64> = est.dots.iter().filter_map(|d| d.psf).map(|p| p.sigma()).filter(|v| v.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    s.get(s.len() / 2).copied()
}

fn write_overlay(out: &Path, img: &GrayImage, ds: &Dataset, est: Option<&PoseEstimate>, params: &VisionParams) -> Result<()> {
    let dp = DotParams { polarity: ds.pattern.polarity, ..params.dots.clone() };
    let found = detect_dots(img, &dp).map(|d| d.dots).unwrap_or_default();
    let ov = draw_overlay(img, &ds.camera, &ds.pattern, &found, est).with_context(|| format!("drawing the overlay {}", out.display()))?;
    let buf = image::RgbImage::from_raw(ov.width, ov.height, ov.rgb).context("overlay buffer size")?;
    let mut bytes = Vec::new();
    buf.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).with_context(|| format!("encoding {}", out.display()))?;
    jointfree_scene::write_atomic(out, &bytes).with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let ds = Dataset::load(&args.dataset).with_context(|| format!("loading the data set {}", args.dataset.display()))?;
    let jobs = jobs(&args, &ds)?;
    let params = VisionParams::default();
    let many = jobs.len() > 1 || args.input.is_dir();
    if let (Some(dir), true) = (&args.overlay, many) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating the overlay folder {}", dir.display()))?;
    }
    let mut out = Vec::with_capacity(jobs.len());
    let mut posed = 0usize;
    for job in &jobs {
        let img = match GrayImage::load_png(&job.path) {
            Ok(i) => i,
            Err(e) => {
                tracing::warn!("{}: {e}", job.file);
                out.push(json!({"file": job.file, "ok": false, "error": e.to_string()}));
                continue;
            }
        };
        let result = locate_pattern(&img, &ds.camera, &ds.pattern, &params);
        match &result {
            Ok(est) => {
                posed += 1;
                tracing::debug!("{}: {} dots, rms {:.4} px", job.file, est.dots_identified, est.reprojection_rms_px);
                out.push(summary(&job.file, est));
            }
            Err(e) => {
                tracing::warn!("{}: no pose: {e}", job.file);
                out.push(json!({"file": job.file, "ok": false, "error": e.to_string()}));
            }
        }
        if let Some(ov) = &args.overlay {
            let target = if many {
                let stem = job.path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "image".into());
                ov.join(format!("{stem}-overlay.png"))
            } else {
                ov.clone()
            };
            if let Err(e) = write_overlay(&target, &img, &ds, result.as_ref().ok(), &params) {
                tracing::warn!("{}: {e:#}", job.file);
            }
        }
    }
    tracing::info!("{posed} of {} images posed", jobs.len());
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    // A closed pipe (`| head`) ends the listing quietly.
    let mut emit = |line: String| match writeln!(stdout, "{line}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    };
    if args.json {
        emit(serde_json::to_string_pretty(&Value::Array(out))?)?;
    } else {
        for v in &out {
            let file = v["file"].as_str().unwrap_or("?");
            if v["ok"].as_bool() == Some(true) {
                let t = &v["translation"];
                let r = &v["rotation"];
                let f = |x: &Value| x.as_f64().unwrap_or(f64::NAN);
                emit(format!(
                    "{file}: t = [{:.6}, {:.6}, {:.6}] m, r = [{:.6}, {:.6}, {:.6}] rad, {}/{} dots, rms {:.4} px",
                    f(&t[0]), f(&t[1]), f(&t[2]), f(&r[0]), f(&r[1]), f(&r[2]),
                    v["dots_identified"], v["dots_found"], f(&v["reprojection_rms_px"])
                ))?;
            } else {
                emit(format!("{file}: no pose: {}", v["error"].as_str().unwrap_or("?")))?;
            }
        }
    }
    Ok(())
}
