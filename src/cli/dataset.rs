// Placeholder until the `dataset` command lands; replaced by its owner.
use anyhow::{bail, Result};

/// Arguments of `jointfree dataset`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    bail!("`jointfree dataset` is not built yet")
}
