// Placeholder until the `render` command lands; replaced by its owner.
use anyhow::{bail, Result};

/// Arguments of `jointfree render`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    bail!("`jointfree render` is not built yet")
}
