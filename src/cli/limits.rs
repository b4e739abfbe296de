use std::path::PathBuf;

use anyhow::{bail, Result};
use jointfree_kinematics::limits::limit_poses;
use serde_json::json;

/// Arguments of `jointfree limits`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario TOML file, or a built-in name (`default`, `dense`, `sharp`).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Use the robot's true geometry (ground truth) instead of its CAD model.
    #[arg(long)]
    truth: bool,
    /// Print one JSON document instead of the table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let s = super::load_scenario(args.scenario.as_deref())?;
    let (model, limits) = if args.truth { (s.true_model(), s.true_limits()) } else { (s.nominal_model(), s.nominal_limits()) };
    let poses = limit_poses(&model, &limits, &s.home_pose());
    let unreachable = poses.iter().filter(|p| p.result.is_err()).count();
    if args.json {
        let rows: Vec<_> = poses
            .iter()
            .map(|p| match &p.result {
                Ok(sol) => {
                    let cp = s.camera_from_pattern(&sol.fixed_from_mobile);
                    json!({"index": p.index, "legs": p.legs.map(|l| l.as_str()), "reachable": true,
                        "translation": cp.translation.vector.as_slice(), "rotation": cp.rotation.scaled_axis().as_slice(),
                        "condition": p.condition})
                }
                Err(e) => json!({"index": p.index, "legs": p.legs.map(|l| l.as_str()), "reachable": false, "error": e.to_string()}),
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&json!({"scenario": s.name, "poses": rows, "unreachable": unreachable}))?);
    } else {
        println!("Joint-limit configurations of scenario `{}` ({} model), camera_from_pattern:", s.name, if args.truth { "true" } else { "CAD" });
        println!("{:>3}  {:<6}  {:>28}  {:>28}  {:>6}", "#", "legs", "translation (mm)", "rotation u.theta (mrad)", "cond");
        for p in &poses {
            let legs: String = p.legs.iter().map(|l| if l.as_str() == "max" { '+' } else { '-' }).collect();
            match &p.result {
                Ok(sol) => {
                    let cp = s.camera_from_pattern(&sol.fixed_from_mobile);
                    let t = cp.translation.vector * 1e3;
                    let r = cp.rotation.scaled_axis() * 1e3;
                    println!(
                        "{:>3}  {legs:<6}  {:>8.2} {:>8.2} {:>9.2}  {:>8.1} {:>8.1} {:>9.1}  {:>6.1}",
                        p.index, t.x, t.y, t.z, r.x, r.y, r.z, p.condition
                    );
                }
                Err(e) => println!("{:>3}  {legs:<6}  unreachable: {e}", p.index),
            }
        }
        let worst = poses.iter().filter(|p| p.result.is_ok()).map(|p| p.condition).fold(0.0, f64::max);
        println!("{} of 64 reachable; worst condition number of D_inv {worst:.1}", 64 - unreachable);
    }
    if unreachable > 0 {
        bail!("{unreachable} of the 64 joint-limit configurations are unreachable");
    }
    Ok(())
}
