//! PNG plots of a servo run, like the paper's Figs. 6-10: translation error,
//! rotation error and joint errors against time, and leg lengths against
//! their limits.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use jointfree_kinematics::LEGS;
use plotters::prelude::*;

use jointfree_rig::{ErrorNorms, ServoRun};

const SIZE: (u32, u32) = (1000, 600);
const LEG_COLORS: [RGBColor; LEGS] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// One named series of (time, value) points.
struct Series {
    name: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
    dashed: bool,
}

/// How a mechanism's joints are named on the plots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Joints {
    /// One joint: "leg", "arm".
    pub name: &'static str,
    /// All of them as plotted: "leg lengths", "arm angles".
    pub quantity: &'static str,
    pub unit: &'static str,
    /// The joint plot's file.
    pub file: &'static str,
}

impl Joints {
    pub const LEGS: Joints = Joints { name: "leg", quantity: "leg lengths", unit: "m", file: "leg_lengths.png" };
    pub const DELTA_ARMS: Joints = Joints { name: "arm", quantity: "arm angles", unit: "rad", file: "arm_angles.png" };
}

/// Writes `translation_error.png`, `rotation_error.png` (and their
/// `*_log10.png`), `joint_errors.png` and the joints against their limits
/// (`leg_lengths.png`, a Delta's `arm_angles.png`) into `dir` (created if
/// needed); returns their paths. `goal_joints` are the true joint values at
/// the goal (joint errors are taken against them); `min`, `max` are the
/// limits drawn on the joint plot.
pub fn write_servo_plots<const N: usize>(run: &ServoRun<N>, dir: &Path, title: &str, goal_joints: Option<[f64; N]>, (min, max): (&[f64; N], &[f64; N]), joints: Joints) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating the plot folder {}", dir.display()))?;
    let records: Vec<_> = run.records.iter().chain(run.final_frame.iter()).collect();
    let norms = |true_error: bool| -> Vec<(f64, ErrorNorms)> {
        records
            .iter()
            .filter_map(|r| if true_error { r.s_true } else { r.s }.map(|s| (r.time, ErrorNorms::of(&s))))
            .collect()
    };
    let (meas, truth) = (norms(false), norms(true));
    let mut out = Vec::new();

    let series = |v: &[(f64, ErrorNorms)], f: fn(&ErrorNorms) -> f64, name: &str, color: RGBColor, dashed: bool| Series {
        name: name.into(),
        color,
        points: v.iter().map(|(t, e)| (*t, f(e))).collect(),
        dashed,
    };
    let p = dir.join("translation_error.png");
    line_plot(
        &p,
        &format!("{title}: translation error ‖ᵐt_m*‖"),
        "m",
        &[
            series(&meas, |e| e.translation, "measured", LEG_COLORS[0], false),
            series(&truth, |e| e.translation, "true", LEG_COLORS[3], true),
        ],
        &[],
    )?;
    out.push(p);
    let p = dir.join("rotation_error.png");
    line_plot(
        &p,
        &format!("{title}: rotation error θ"),
        "rad",
        &[
            series(&meas, |e| e.rotation, "measured", LEG_COLORS[0], false),
            series(&truth, |e| e.rotation, "true", LEG_COLORS[3], true),
        ],
        &[],
    )?;
    out.push(p);
    // The same on a log scale: the residual near the goal, where friction
    // and vision's noise show, is invisible on the linear plots.
    let log = |v: &[(f64, ErrorNorms)], f: fn(&ErrorNorms) -> f64, name: &str, color: RGBColor, dashed: bool| Series {
        name: name.into(),
        color,
        points: v.iter().filter(|(_, e)| f(e) > 0.0).map(|(t, e)| (*t, f(e).log10())).collect(),
        dashed,
    };
    for (file, what, unit, f) in [
        ("translation_error_log10.png", "translation error, log10", "log10(m)", (|e: &ErrorNorms| e.translation) as fn(&ErrorNorms) -> f64),
        ("rotation_error_log10.png", "rotation error, log10", "log10(rad)", |e: &ErrorNorms| e.rotation),
    ] {
        let p = dir.join(file);
        line_plot(
            &p,
            &format!("{title}: {what}"),
            unit,
            &[log(&meas, f, "measured", LEG_COLORS[0], false), log(&truth, f, "true", LEG_COLORS[3], true)],
            &[],
        )?;
        out.push(p);
    }

    let legs = |f: &dyn Fn(usize, &[f64; N]) -> f64| -> Vec<Series> {
        (0..N)
            .map(|i| Series {
                name: format!("{} {}", joints.name, i + 1),
                color: LEG_COLORS[i % LEGS],
                points: records.iter().filter_map(|r| r.leg_lengths_true.map(|q| (r.time, f(i, &q)))).collect(),
                dashed: false,
            })
            .collect()
    };
    if let Some(goal_q) = goal_joints {
        let p = dir.join("joint_errors.png");
        line_plot(&p, &format!("{title}: joint errors q − q*"), joints.unit, &legs(&|i, q| q[i] - goal_q[i]), &[])?;
        out.push(p);
    }
    let p = dir.join(joints.file);
    let mut bounds = Vec::new();
    let lo = min.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = max.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    bounds.push(("min limit".to_string(), lo));
    bounds.push(("max limit".to_string(), hi));
    line_plot(&p, &format!("{title}: {} and their limits", joints.quantity), joints.unit, &legs(&|i, q| q[i]), &bounds)?;
    out.push(p);
    Ok(out)
}

/// Writes `monitor.png`: each leg's estimated joint shift ‖δB_i‖ (µm)
/// against time, with a dashed vertical line where a leg raised its alarm.
pub fn write_monitor_plot(history: &[(f64, [crate::mcap_log::MonitorLeg; LEGS])], alarms: &[jointfree_calib::monitor::Alarm], dir: &Path, title: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating the plot folder {}", dir.display()))?;
    let mut series: Vec<Series> = (0..LEGS)
        .map(|i| Series {
            name: format!("leg {}", i + 1),
            color: LEG_COLORS[i],
            points: history
                .iter()
                .filter(|(_, l)| l[i].shift_m.len() == 3)
                .map(|(t, l)| (*t, 1e6 * l[i].shift_m.iter().map(|x| x * x).sum::<f64>().sqrt()))
                .collect(),
            dashed: false,
        })
        .collect();
    let top = series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).fold(1.0, f64::max);
    for a in alarms {
        series.push(Series { name: format!("alarm, leg {}", a.leg + 1), color: LEG_COLORS[a.leg], points: vec![(a.t, 0.0), (a.t, top)], dashed: true });
    }
    let p = dir.join("monitor.png");
    line_plot(&p, &format!("{title}: model monitor, estimated joint shift ‖δB_i‖"), "µm", &series, &[])?;
    Ok(p)
}

/// A linear-axis line plot with a legend; `hlines` are horizontal markers.
fn line_plot(path: &Path, title: &str, unit: &str, series: &[Series], hlines: &[(String, f64)]) -> Result<()> {
    let pts = || series.iter().flat_map(|s| s.points.iter()).filter(|(t, v)| t.is_finite() && v.is_finite());
    let (mut t0, mut t1) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(t, v) in pts() {
        t0 = t0.min(t);
        t1 = t1.max(t);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    for (_, v) in hlines {
        v0 = v0.min(*v);
        v1 = v1.max(*v);
    }
    if !(t0.is_finite() && v0.is_finite()) {
        return Err(anyhow!("nothing to plot in {}", path.display()));
    }
    if t1 <= t0 {
        t1 = t0 + 1.0;
    }
    let pad = ((v1 - v0) * 0.05).max(1e-9);
    let (v0, v1) = (v0 - pad, v1 + pad);
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    // Drawn in memory, then written atomically: no half-written PNG.
    let mut pixels = vec![0u8; SIZE.0 as usize * SIZE.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(90)
            .build_cartesian_2d(t0..t1, v0..v1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(unit)
            // Snap the rounding noise of a tick at zero to zero.
            .y_label_formatter(&|v| if v.abs() < 1e-9 * (v1 - v0) { "0".to_string() } else { format!("{v:.3e}") })
            .draw()
            .map_err(|e| err(&e))?;
        for s in series {
            let color = s.color;
            let data = s.points.iter().copied().filter(|(t, v)| t.is_finite() && v.is_finite());
            if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(data, 8, 5, color.stroke_width(2)))
                    .map_err(|e| err(&e))?
                    .label(s.name.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            } else {
                chart
                    .draw_series(LineSeries::new(data, color.stroke_width(2)))
                    .map_err(|e| err(&e))?
                    .label(s.name.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            }
        }
        for (name, v) in hlines {
            let v = *v;
            chart
                .draw_series(DashedLineSeries::new([(t0, v), (t1, v)], 10, 6, BLACK.stroke_width(1)))
                .map_err(|e| err(&e))?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    let mut bytes = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut bytes),
        &pixels,
        SIZE.0,
        SIZE.1,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| err(&e))?;
    jointfree_scene::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_scene::Scenario;

    #[test]
    fn four_plots_of_a_run() {
        let s = Scenario::default_scenario();
        let run = crate::servo_log::tests::sample_run();
        let dir = tempfile::tempdir().expect("temp dir");
        let goal_q = s.true_model().leg_lengths(&s.servo_poses().0);
        let files = write_servo_plots(&run, dir.path(), "test", Some(goal_q), (&s.true_limits().min, &s.true_limits().max), Joints::LEGS).expect("plots");
        assert_eq!(files.len(), 6);
        for f in files {
            let img = image::open(&f).expect("a PNG").to_rgb8();
            assert_eq!((img.width(), img.height()), SIZE);
            // Something was drawn: the series colours are there.
            let coloured = img.pixels().filter(|p| p.0 == [LEG_COLORS[0].0, LEG_COLORS[0].1, LEG_COLORS[0].2]).count();
            assert!(coloured > 500, "{}: {coloured} pixels of the first series", f.display());
        }
        // Nothing to plot is an error that names the file, not a blank image.
        let empty = ServoRun { records: vec![], final_frame: None, ..run };
        let e = write_servo_plots(&empty, dir.path(), "x", None, (&s.true_limits().min, &s.true_limits().max), Joints::LEGS).expect_err("empty").to_string();
        assert!(e.contains("translation_error.png"), "{e}");
    }
}
