// Placeholder until the `calibrate` command lands; replaced by its owner.
use anyhow::{bail, Result};

/// Arguments of `jointfree calibrate`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    bail!("`jointfree calibrate` is not built yet")
}
