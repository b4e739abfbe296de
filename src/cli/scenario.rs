use anyhow::{bail, Result};

/// Arguments of `jointfree scenario`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which built-in scenario: `default` (9-dot pattern), `dense` (7x7) or
    /// `realistic` (the default rig through a realistic camera: blur, shot
    /// noise, vignetting).
    #[arg(default_value = "default")]
    name: String,
}

pub fn run(args: Args) -> Result<()> {
    let text = match args.name.as_str() {
        "default" => jointfree_scene::scenario::DEFAULT_SCENARIO,
        "dense" => jointfree_scene::scenario::DENSE_SCENARIO,
        "realistic" => jointfree_scene::scenario::REALISTIC_SCENARIO,
        other => bail!("unknown built-in scenario {other:?}: expected `default`, `dense` or `realistic`"),
    };
    print!("{text}");
    Ok(())
}
