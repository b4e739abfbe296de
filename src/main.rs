//! `jointfree`: vision-based self-calibration and control of a Gough-Stewart
//! platform without joint sensors (Andreff & Martinet 2009).

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cli;
mod synth;
mod delta_synth;
mod mcap_log;
mod plots;
mod loop_bench;
mod servo_log;

/// Closes a parallel robot's control loop from camera pixels to leg
/// velocities, with no joint sensors: render, detect, calibrate, servo.
#[derive(Debug, Parser)]
#[command(name = "jointfree", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The 64 joint-limit configurations of a scenario's robot: pose,
    /// reachability and conditioning of each.
    Limits(cli::limits::Args),
    /// Prints a built-in scenario as TOML, to start a scenario file from.
    Scenario(cli::scenario::Args),
    /// Renders one camera image of the pattern (or the whole robot) at a pose,
    /// with its ground truth.
    Render(cli::render::Args),
    /// Writes a calibration data-set folder: the 64 joint-limit images, free
    /// poses, dataset.toml and truth.toml.
    Dataset(cli::dataset::Args),
    /// Finds the pattern in images and prints its pose camera_from_pattern.
    Detect(cli::detect::Args),
    /// Calibrates A_i and B_i from an image folder, without joint readings.
    Calibrate(cli::calibrate::Args),
    /// Estimates the camera's intrinsics and distortion from the images of
    /// a data-set folder, from dataset.toml's camera as a rough guess.
    Camera(cli::camera::Args),
    /// Servos the simulated robot from pixels to leg velocities (PBVS).
    Servo(cli::servo::Args),
    /// Runs the render, vision, calibration and loop benchmarks, each beside
    /// a baseline measured in the same run.
    Bench(cli::bench::Args),
    /// The whole story on the default scenario: render the calibration
    /// folder, calibrate with and without joint readings, servo with each
    /// gain, and report against the paper.
    Demo(cli::demo::Args),
    /// Runs vision and calibration again on the images an MCAP log holds.
    Replay(cli::replay::Args),
    /// The README's figure tables from the figures the tests and `bench`
    /// recorded (scripts/report runs them all), and what moved.
    Report(cli::report::Args),
    /// The simulated rig in its own process, behind the rig protocol (TCP):
    /// `jointfree servo --rig ADDR` drives it.
    RigSim(cli::rig_sim::Args),
}

fn main() -> Result<()> {
    // Mesa's Vulkan device-select layer probes for a Wayland display and
    // complains on stderr when there is none; wgpu picks the adapter itself.
    // Set before any thread starts.
    if std::env::var_os("NODEVICE_SELECT").is_none() && std::env::var_os("MESA_VK_DEVICE_SELECT").is_none() {
        std::env::set_var("NODEVICE_SELECT", "1");
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Limits(args) => cli::limits::run(args),
        Command::Scenario(args) => cli::scenario::run(args),
        Command::Render(args) => cli::render::run(args),
        Command::Dataset(args) => cli::dataset::run(args),
        Command::Detect(args) => cli::detect::run(args),
        Command::Calibrate(args) => cli::calibrate::run(args),
        Command::Camera(args) => cli::camera::run(args),
        Command::Servo(args) => cli::servo::run(args),
        Command::Bench(args) => cli::bench::run(args),
        Command::Demo(args) => cli::demo::run(args),
        Command::Replay(args) => cli::replay::run(args),
        Command::Report(args) => cli::report::run(args),
        Command::RigSim(args) => cli::rig_sim::run(args),
    }
}
