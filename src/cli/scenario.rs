use anyhow::{bail, Result};

/// Arguments of `jointfree scenario`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which built-in scenario: `default` (9-dot pattern, seen through a
    /// realistic camera: blur σ 0.7 px, shot and read noise, vignetting,
    /// 8 bits), `dense` (7x7, same camera), `sharp` (the default rig
    /// through an ideal lens) or `delta` (a Delta robot, same camera).
    #[arg(default_value = "default")]
    name: String,
}

pub fn run(args: Args) -> Result<()> {
    let text = match args.name.as_str() {
        "default" => jointfree_scene::scenario::DEFAULT_SCENARIO,
        "dense" => jointfree_scene::scenario::DENSE_SCENARIO,
        "sharp" => jointfree_scene::scenario::SHARP_SCENARIO,
        "delta" => jointfree_scene::delta::DELTA_SCENARIO,
        other => bail!("unknown built-in scenario {other:?}: expected `default`, `dense`, `sharp` or `delta`"),
    };
    print!("{text}");
    Ok(())
}
