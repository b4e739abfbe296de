//! `jointfree`: vision-based self-calibration and control of a Gough-Stewart
//! platform without joint sensors (Andreff & Martinet 2009).

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cli;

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
    /// Servos the simulated robot from pixels to leg velocities (PBVS).
    Servo(cli::servo::Args),
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Limits(args) => cli::limits::run(args),
        Command::Scenario(args) => cli::scenario::run(args),
        Command::Render(args) => cli::render::run(args),
        Command::Dataset(args) => cli::dataset::run(args),
        Command::Detect(args) => cli::detect::run(args),
        Command::Calibrate(args) => cli::calibrate::run(args),
        Command::Servo(args) => cli::servo::run(args),
    }
}
