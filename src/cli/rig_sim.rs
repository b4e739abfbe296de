//! `jointfree rig-sim`: the simulated rig in its own process, behind the
//! rig protocol: it renders its camera's frames, takes leg-velocity
//! commands, and stops the legs when the commands stop (its watchdog).

use std::time::Duration;

use anyhow::{anyhow, bail, Result};
use jointfree_control::servo_error;
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::LEGS;
use jointfree_render::Renderer;
use jointfree_rig::{ErrorNorms, LegActuators, RigServer, ServeOptions, SimulatedRig};
use serde_json::json;

/// Arguments of `jointfree rig-sim`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Examples:
  jointfree rig-sim --listen 127.0.0.1:7450 --once --json    then, in another shell:
  jointfree servo --rig 127.0.0.1:7450 --gain 8 --json")]
pub struct Args {
    /// Address to listen on, HOST:PORT (port 0: any free port, printed on stderr).
    #[arg(long)]
    pub listen: String,
    /// Scenario file, or a built-in name (`default`, `dense`, `sharp`).
    #[arg(long)]
    pub scenario: Option<std::path::PathBuf>,
    /// Serve one controller and exit when it leaves.
    #[arg(long)]
    pub once: bool,
    /// Print a JSON summary on stdout when done (with --once).
    #[arg(long)]
    pub json: bool,
    /// Ideal actuators: no lag, friction or backlash (the scenario's otherwise).
    #[arg(long)]
    pub ideal: bool,
    /// Render the whole robot, not only the pattern.
    #[arg(long)]
    pub full_scene: bool,
    /// Stop the legs when no valid command came this many ms after a frame
    /// (default: 3 frame periods).
    #[arg(long)]
    pub watchdog_ms: Option<f64>,
    /// Send frames at the camera's frame rate (wall clock) rather than as
    /// soon as the command for the previous one came.
    #[arg(long)]
    pub paced: bool,
}

pub fn run(args: Args) -> Result<()> {
    let scenario = super::load_scenario(args.scenario.as_deref())?;
    let (goal, start) = scenario.servo_poses();
    let renderer = Renderer::new(&scenario.camera_model()).map_err(|e| anyhow!("no GPU adapter for rendering the camera images: {e}"))?;
    let actuators = if args.ideal { ActuatorModel::ideal() } else { scenario.actuators };
    let mut rig = SimulatedRig::new(&scenario, actuators, start, Some(renderer))?;
    if args.full_scene {
        rig = rig.with_full_scene()?;
    }
    let watchdog = match args.watchdog_ms {
        Some(ms) if ms.is_finite() && ms > 0.0 => Some(Duration::from_secs_f64(ms / 1e3)),
        Some(ms) => bail!("--watchdog-ms must be finite and > 0, got {ms}"),
        None => None,
    };
    let options = ServeOptions { watchdog, once: args.once, paced: args.paced, name: format!("jointfree rig-sim ({})", scenario.name), ..ServeOptions::default() };
    let server = RigServer::bind(args.listen.as_str())?;
    // Tests and scripts read the bound address (port 0 picks one) from this line.
    eprintln!("rig-sim: listening on {}", server.local_addr()?);
    let summary = server.serve(&mut rig, &options, |_| {})?;

    // Where the robot came to rest, and whether it stays there.
    let q_rest = rig.robot().leg_lengths();
    for _ in 0..10 {
        rig.send(&[0.0; LEGS])?;
    }
    let drift = rig.robot().leg_lengths().iter().zip(&q_rest).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let e = ErrorNorms::of(&servo_error(&rig.robot().pose(), &goal));
    let v = json!({
        "final_true": {"translation_error": e.translation, "rotation_error": e.rotation},
        "commands": summary.commands,
        "refused": summary.refused,
        "watchdog_stops": summary.watchdog_stops,
        "frames": summary.frames,
        "sessions": summary.sessions,
        "ended": summary.last_end.as_ref().map(|e| e.as_str()),
        "end_detail": summary.last_end.as_ref().map(|e| format!("{e:?}")),
        "stop_after_ms": summary.stop_after_ms,
        "leg_drift_after_stop_m": drift,
        "latency_ms": {"p50": summary.latency_quantile_ms(0.5), "p99": summary.latency_quantile_ms(0.99), "max": summary.latency_quantile_ms(1.0)},
        "simulated_s": rig.robot().time(),
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "rig-sim: {} commands ({} refused), {} watchdog stops; final error {:.4} mm / {:.4} mrad; ended: {}",
            summary.commands,
            summary.refused,
            summary.watchdog_stops,
            e.translation * 1e3,
            e.rotation * 1e3,
            summary.last_end.as_ref().map_or("-", |e| e.as_str())
        );
    }
    Ok(())
}
