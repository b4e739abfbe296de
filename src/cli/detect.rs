// Placeholder until the `detect` command lands; replaced by its owner.
use anyhow::{bail, Result};

/// Arguments of `jointfree detect`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    bail!("`jointfree detect` is not built yet")
}
