//! `jointfree render`: one camera image at one pose, with its ground truth.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use jointfree_kinematics::limits::limit_poses;
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_render::{PatternLook, Renderer, RobotLook};
use jointfree_scene::scenario::ImageSpec;
use nalgebra::Vector3;
use serde_json::json;

/// Arguments of `jointfree render`.
///
/// Renders what the scenario's camera sees with the platform at a pose:
/// the home pose by default, a joint-limit configuration of the true robot
/// (`--limits 37`: bit i set = leg i at its maximum), or any platform pose
/// (`--pose tx,ty,tz,rx,ry,rz`, base_from_platform, metres and a rotation
/// vector in radians). Writes the PNG and, with `--truth`, a TOML file with
/// the pose, the true leg lengths and every dot's projected centre, true
/// area centroid, area and visibility.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// PNG file to write.
    #[arg(long)]
    out: PathBuf,
    /// Scenario TOML file, or a built-in name (`default`, `dense`, `sharp`).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Joint-limit configuration 0..=63 of the true robot.
    #[arg(long, conflicts_with = "pose")]
    limits: Option<usize>,
    /// Platform pose base_from_platform: tx,ty,tz,rx,ry,rz.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pose: Option<Vec<f64>>,
    /// Draw the whole robot (base, legs, platform, plate) with depth.
    #[arg(long)]
    robot: bool,
    /// No blur, noise or vignetting: the exact image (bit depth kept).
    #[arg(long)]
    ideal: bool,
    /// 16-bit output regardless of the scenario.
    #[arg(long)]
    sixteen: bool,
    /// Frame index for the noise seed.
    #[arg(long, default_value_t = 0)]
    frame: u64,
    /// Ground-truth TOML file to write beside the image.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Print the truth as one JSON document on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let s = super::load_scenario(args.scenario.as_deref())?;
    let model = s.true_model();
    let fixed_from_mobile = match (&args.limits, &args.pose) {
        (Some(k), _) => {
            if *k >= 64 {
                bail!("--limits {k}: a joint-limit configuration is 0..=63");
            }
            let poses = limit_poses(&model, &s.true_limits(), &s.home_pose());
            let p = &poses[*k];
            p.result.as_ref().map(|sol| sol.fixed_from_mobile).map_err(|e| anyhow::anyhow!("joint-limit configuration {k} is unreachable: {e}"))?
        }
        (None, Some(v)) => {
            if v.len() != 6 || v.iter().any(|x| !x.is_finite()) {
                bail!("--pose must be six finite numbers tx,ty,tz,rx,ry,rz, got {v:?}");
            }
            s.fixed_from_mobile(&pose_from_vectors(Vector3::new(v[0], v[1], v[2]), Vector3::new(v[3], v[4], v[5])))
        }
        (None, None) => s.home_pose(),
    };
    let camera_from_pattern = s.camera_from_pattern(&fixed_from_mobile);
    let mut image = s.image.clone();
    if args.ideal {
        image = ImageSpec { blur_sigma: 0.0, vignetting: 0.0, read_noise: 0.0, full_well: 0.0, ..image };
    }
    if args.sixteen {
        image.bit_depth = 16;
    }
    let look = PatternLook::from_scenario(&s);
    let mut renderer = Renderer::new(&s.camera_model()).context("opening the renderer")?;
    let frame = if args.robot {
        if s.camera.configuration != jointfree_scene::Configuration::EyeToHand {
            bail!("--robot draws eye-to-hand rigs only (scenario `{}` is eye-in-hand)", s.name);
        }
        renderer.render_scene(&look, &RobotLook::from_scenario(&s), &camera_from_pattern, &image, args.frame)?
    } else {
        renderer.render_pattern(&look, &camera_from_pattern, &image, args.frame)?
    };
    frame.image.save_png(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    let q = model.leg_lengths(&fixed_from_mobile);
    let t = camera_from_pattern.translation.vector;
    let r = camera_from_pattern.rotation.scaled_axis();
    let list = |v: &[f64]| format!("[{}]", v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", "));
    if let Some(path) = &args.truth {
        let mut text = format!(
            "# Ground truth of {}\nimage = \"{}\"\nadapter = \"{}\"\ntranslation = {}   # camera_from_pattern\nrotation = {}\nleg_lengths = {}\n",
            args.out.display(),
            args.out.display(),
            renderer.adapter_name(),
            list(t.as_slice()),
            list(r.as_slice()),
            list(&q)
        );
        for d in &frame.truth.dots {
            text.push_str(&format!(
                "\n[[dot]]\nid = {}\ncenter_px = {}\ncentroid_px = {}\narea_px = {:?}\nvisible = {}\n",
                d.id,
                list(&[d.center_px.x, d.center_px.y]),
                list(&[d.centroid_px.x, d.centroid_px.y]),
                d.area_px,
                d.visible
            ));
        }
        if text.contains("NaN") {
            bail!("refusing to write a non-finite truth to {} (a dot is behind the camera)", path.display());
        }
        jointfree_scene::write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    }
    let visible = frame.truth.dots.iter().filter(|d| d.visible).count();
    tracing::info!("wrote {} ({} of {} dots visible) on {}", args.out.display(), visible, frame.truth.dots.len(), renderer.adapter_name());
    if args.json {
        let dots: Vec<_> = frame
            .truth
            .dots
            .iter()
            .map(|d| json!({"id": d.id, "center_px": [d.center_px.x, d.center_px.y], "centroid_px": [d.centroid_px.x, d.centroid_px.y], "area_px": d.area_px, "visible": d.visible}))
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({"image": args.out.display().to_string(), "translation": t.as_slice(), "rotation": r.as_slice(), "leg_lengths": q, "dots": dots}))?
        );
    }
    Ok(())
}
