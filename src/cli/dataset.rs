//! `jointfree dataset`: a synthetic calibration data set.

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde_json::json;

use jointfree_scene::{AnyScenario, Mechanism};

use crate::delta_synth::write_delta_dataset;
use crate::synth::{write_dataset, DatasetOptions};

/// Arguments of `jointfree dataset`.
///
/// Drives the simulated rig (the scenario's true geometry, true joint
/// limits and imperfect actuators) to each of the 64 configurations with
/// every leg at a joint limit, renders what the camera sees there, adds
/// images at free poses, and writes DIR/images/*.png, DIR/dataset.toml
/// (camera, pattern, leg states, encoder readings with unknown offsets) and
/// DIR/truth.toml (the true A_i, B_i, limits and poses). The same scenario
/// gives a byte-identical folder.
///
/// A Delta scenario (`--scenario delta`, or a file with `mechanism =
/// "delta"`): each arm pressed against each of its stops while the other
/// two visit a grid of angles, then the 8 all-stop combinations
/// (images/stops_NN.png), free poses (images/free_NN.png), dataset.toml
/// with `mechanism = "delta"` (three arm states, encoder readings in rad),
/// truth.toml and DIR/cad.toml (the CAD model, the start of its
/// calibration).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder to write (created if missing; existing files are replaced).
    #[arg(long)]
    out: PathBuf,
    /// Scenario TOML file, or a built-in name (`default`, `dense`, `sharp`, `delta`).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Images at free poses (default: the scenario's `free_images`).
    #[arg(long)]
    free: Option<usize>,
    /// Print one JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let scenario = super::load_any_scenario(args.scenario.as_deref())?;
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {} exists and is not a folder", args.out.display());
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} images ({elapsed})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix("rendering");
    let options = DatasetOptions { free_images: args.free };
    let mut progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let (summary, name, mechanism, at_stops) = match &scenario {
        AnyScenario::GoughStewart(s) => (write_dataset(s, &args.out, &options, &mut progress), &s.name, Mechanism::GoughStewart, "at joint limits"),
        AnyScenario::Delta(s) => (write_delta_dataset(s, &args.out, &options, &mut progress), &s.name, Mechanism::Delta, "with an arm at a stop"),
    };
    bar.finish_and_clear();
    let summary = summary?;
    tracing::info!(
        "wrote {} images ({} {at_stops}, {} free) to {} in {:.1} s on {} (simulation {:.0} ms, rendering {:.0} ms)",
        summary.images,
        summary.limit_images,
        summary.free_images,
        summary.root.display(),
        summary.total_ms / 1e3,
        summary.adapter,
        summary.simulate_ms,
        summary.render_ms
    );
    if summary.images_with_hidden_dots > 0 {
        tracing::warn!("{} images have dots not fully in view", summary.images_with_hidden_dots);
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "out": summary.root.display().to_string(), "scenario": name, "mechanism": mechanism.as_str(), "images": summary.images,
                "limit_images": summary.limit_images, "free_images": summary.free_images,
                "images_with_hidden_dots": summary.images_with_hidden_dots, "adapter": summary.adapter,
                "simulate_ms": summary.simulate_ms, "render_ms": summary.render_ms, "total_ms": summary.total_ms,
            }))?
        );
    }
    Ok(())
}
