// Placeholder until the `servo` command lands; replaced by its owner.
use anyhow::{bail, Result};

/// Arguments of `jointfree servo`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    bail!("`jointfree servo` is not built yet")
}
