//! `jointfree demo`: the whole story on one scenario. Renders the 64-image
//! calibration folder, calibrates it joint-free and with joint readings and
//! compares the two, servos from the paper's initial pose with each gain
//! (ideal actuators, then with friction and backlash), and prints a report
//! beside the paper's figures. Everything it makes stays in `--out`.
//!
//! Each step runs this same binary's subcommand (`dataset`, `calibrate`,
//! `detect`, `servo`) and reads its JSON summary, so the demo exercises
//! exactly what a user runs by hand, and each step's files can be redone
//! alone with the command the report prints.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use jointfree_scene::dataset::{Calibration, Dataset};
use jointfree_scene::GrayImage;
use serde_json::Value;

use crate::mcap_log::RunLog;

/// Arguments of `jointfree demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder for everything the demo writes (data set, calib.toml, plots,
    /// overlays, MCAP logs).
    #[arg(long, default_value = "jointfree-demo")]
    out: PathBuf,
    /// Scenario TOML file, or a built-in name (`default`, `dense`, `sharp`).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Only the ideal-actuator servo runs (faster).
    #[arg(long)]
    quick: bool,
}

/// The paper's Table 1 and section 5.3 figures: (gain, final position
/// error m, final orientation error rad).
const PAPER_FINAL: [(&str, f64, f64); 3] = [("3", 0.0017, 0.008), ("8", 0.0006, 0.003), ("adaptive", 0.0007, 0.004)];

struct Step {
    name: String,
    ms: f64,
}

fn run_json(exe: &Path, args: &[String], steps: &mut Vec<Step>, name: &str) -> Result<Value> {
    let t = Instant::now();
    tracing::debug!("running {} {}", exe.display(), args.join(" "));
    let out = Command::new(exe).args(args).output().with_context(|| format!("starting `jointfree {}`", args.join(" ")))?;
    steps.push(Step { name: name.to_string(), ms: t.elapsed().as_secs_f64() * 1e3 });
    if !out.status.success() {
        bail!("`jointfree {}` failed:\n{}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim_end());
    }
    if out.stdout.iter().all(u8::is_ascii_whitespace) {
        return Ok(Value::Null);
    }
    serde_json::from_slice(&out.stdout).with_context(|| format!("reading the JSON summary of `jointfree {}`", args.join(" ")))
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    let exe = std::env::current_exe().context("locating the jointfree executable")?;
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let scenario_args: Vec<String> = match &args.scenario {
        Some(p) => vec!["--scenario".into(), s(p)],
        None => vec![],
    };
    let scenario = super::load_scenario(args.scenario.as_deref())?;
    let gains: Vec<&str> = vec!["3", "8", "adaptive"];
    let actuators: Vec<bool> = if args.quick { vec![true] } else { vec![true, false] };
    let total = 5 + gains.len() * actuators.len();
    let bar = ProgressBar::new(total as u64);
    bar.set_style(ProgressStyle::with_template("demo [{bar:30}] {pos}/{len} {elapsed_precise} {msg}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    let mut steps = Vec::new();

    // 1. The calibration folder.
    let ds_dir = out.join("dataset");
    bar.set_message("rendering the 64 joint-limit images");
    let mut a = vec!["dataset".to_string(), "--out".into(), s(&ds_dir)];
    a.extend(scenario_args.iter().cloned());
    run_json(&exe, &a, &mut steps, "dataset: render 64 + free images")?;
    bar.inc(1);

    // 2. Calibrations.
    let mut calib = Vec::new();
    for method in ["joint-free", "joints"] {
        bar.set_message(format!("calibrating ({method})"));
        let file = out.join(format!("calib-{method}.toml"));
        let a = vec!["calibrate".into(), s(&ds_dir), "--method".into(), method.into(), "--out".into(), s(&file), "--json".into(), "--truth".into()];
        let v = run_json(&exe, &a, &mut steps, &format!("calibrate --method {method}"))?;
        calib.push((method, file, v));
        bar.inc(1);
    }
    std::fs::copy(&calib[0].1, out.join("calib.toml")).with_context(|| format!("copying {}", calib[0].1.display()))?;
    let c_jf = Calibration::load(&calib[0].1)?;
    let c_j = Calibration::load(&calib[1].1)?;
    let (mut max_a, mut max_b) = (0.0f64, 0.0f64);
    for (l1, l2) in c_jf.legs.iter().zip(&c_j.legs) {
        let d = |x: [f64; 3], y: [f64; 3]| ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt();
        max_a = max_a.max(d(l1.a, l2.a));
        max_b = max_b.max(d(l1.b, l2.b));
    }

    // 3. Detection overlays of a few images.
    bar.set_message("detection overlays");
    let overlays = out.join("overlays");
    let ds = Dataset::load(&ds_dir)?;
    std::fs::create_dir_all(&overlays).with_context(|| format!("creating {}", overlays.display()))?;
    for entry in ds.images.iter().step_by(21) {
        let name = Path::new(&entry.file).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "overlay.png".into());
        let a = vec![
            "detect".into(),
            s(&ds.image_path(entry)),
            "--dataset".into(),
            s(&ds_dir.join("dataset.toml")),
            "--overlay".into(),
            s(&overlays.join(name)),
            "--json".into(),
        ];
        run_json(&exe, &a, &mut steps, "detect + overlay")?;
    }
    bar.inc(1);

    // 4. The data set in an MCAP log, for Foxglove and `jointfree replay`.
    bar.set_message("calibration images → MCAP");
    let t = Instant::now();
    let cal_log_path = out.join("calibration.mcap");
    let text = std::fs::read_to_string(ds_dir.join("dataset.toml")).with_context(|| format!("reading {}", ds_dir.join("dataset.toml").display()))?;
    let log = RunLog::create(&cal_log_path, &ds.camera, &text)?;
    for (k, entry) in ds.images.iter().enumerate() {
        let img = GrayImage::load_png(&ds.image_path(entry))?;
        let legs: [&str; 6] = entry.legs.map(|l| l.as_str());
        log.log_calibration_image(k as f64 * 0.1, &entry.file, &legs, &img)?;
    }
    log.finish()?;
    steps.push(Step { name: "calibration images → MCAP".into(), ms: t.elapsed().as_secs_f64() * 1e3 });
    bar.inc(1);

    // 5. Servo runs.
    let mut servo = Vec::new();
    for &ideal in &actuators {
        for &gain in &gains {
            let tag = format!("{}-{}", if ideal { "ideal" } else { "friction" }, gain);
            bar.set_message(format!("servo λ = {gain}, {}", if ideal { "ideal actuators" } else { "friction + backlash" }));
            let mut a = vec![
                "servo".into(),
                "--calib".into(),
                s(&calib[0].1),
                "--gain".into(),
                gain.into(),
                "--json".into(),
                "--plots".into(),
                s(&out.join("plots").join(&tag)),
                "--mcap".into(),
                s(&out.join(format!("servo-{tag}.mcap"))),
            ];
            if ideal {
                a.push("--ideal".into());
            }
            a.extend(scenario_args.iter().cloned());
            let v = run_json(&exe, &a, &mut steps, &format!("servo {tag}"))?;
            servo.push((gain, ideal, v));
            bar.inc(1);
        }
    }
    bar.finish_and_clear();

    // The report.
    println!("jointfree demo — scenario `{}`; everything is in {}", scenario.name, out.display());
    println!();
    println!("Calibration from {} rendered images (A_i in the camera frame, B_i in the pattern frame), against truth:", ds.images.len());
    println!("{:<12} {:>7} {:>12} {:>12} {:>14} {:>10}", "method", "images", "A_i RMS mm", "B_i RMS mm", "pose err RMS", "solve ms");
    for (method, _, v) in &calib {
        let t = &v["truth"];
        println!(
            "{:<12} {:>7} {:>12.4} {:>12.4} {:>8.4} mm {:>10.2}",
            method,
            v["images_used"],
            f(&t["a_error_rms"]) * 1e3,
            f(&t["b_error_rms"]) * 1e3,
            f(&t["pose_translation_error_rms"]) * 1e3,
            f(&v["solve_ms"])
        );
    }
    println!("largest joint-free vs joint-reading difference: A_i {:.4} mm, B_i {:.4} mm (the paper: < 0.3 mm)", max_a * 1e3, max_b * 1e3);
    println!();
    println!("Table 1 (the paper's servo task) with the joint-free calibration:");
    println!(
        "{:<9} {:<20} {:>17} {:>19} {:>19} {:>17} {:>8}",
        "gain", "actuators", "initial mm / mrad", "final (vision)", "final (true)", "paper final", "time s"
    );
    for (gain, ideal, v) in &servo {
        let paper = PAPER_FINAL.iter().find(|p| p.0 == *gain).map(|p| format!("{:.1} / {:.0}", p.1 * 1e3, p.2 * 1e3)).unwrap_or_default();
        let mm = |e: &Value| format!("{:.4} / {:.4}", f(&e["translation_error"]) * 1e3, f(&e["rotation_error"]) * 1e3);
        println!(
            "{:<9} {:<20} {:>17} {:>19} {:>19} {:>17} {:>8.2}  {}",
            gain,
            if *ideal { "ideal" } else { "friction + backlash" },
            format!("{:.1} / {:.0}", f(&v["initial"]["translation_error"]) * 1e3, f(&v["initial"]["rotation_error"]) * 1e3),
            mm(&v["final_measured"]),
            mm(&v["final_true"]),
            paper,
            f(&v["simulated_s"]),
            v["stopped_because"].as_str().unwrap_or("")
        );
    }
    println!("(paper, initial: 94.2 mm / 312 mrad)");
    println!();
    println!("Files: {}/dataset (the folder), calib.toml, overlays/, plots/<run>/, calibration.mcap and servo-<run>.mcap", out.display());
    println!("Open an .mcap in Foxglove (Image panel: /camera/image with /camera/dots; 3D panel: /tf and /robot/legs; Plot: /servo/state).");
    println!();
    println!("Timings:");
    for st in &steps {
        println!("  {:<40} {:>9.0} ms", st.name, st.ms);
    }
    println!("  {:<40} {:>9.0} ms", "total", t0.elapsed().as_secs_f64() * 1e3);
    Ok(())
}
