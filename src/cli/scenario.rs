use anyhow::{bail, Result};

/// Arguments of `jointfree scenario`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which built-in scenario: `default` (9-dot pattern) or `dense` (7x7).
    #[arg(default_value = "default")]
    name: String,
}

pub fn run(args: Args) -> Result<()> {
    let text = match args.name.as_str() {
        "default" => jointfree_scene::scenario::DEFAULT_SCENARIO,
        "dense" => jointfree_scene::scenario::DENSE_SCENARIO,
        other => bail!("unknown built-in scenario {other:?}: expected `default` or `dense`"),
    };
    print!("{text}");
    Ok(())
}
