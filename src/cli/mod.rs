//! One module per subcommand, each with its `Args` and `run`.

pub mod bench;
pub mod calibrate;
pub mod camera;
pub mod dataset;
pub mod demo;
pub mod detect;
pub mod joint;
pub mod limits;
pub mod render;
pub mod replay;
pub mod report;
pub mod rig_sim;
pub mod scenario;
pub mod servo;

use std::path::Path;

use anyhow::{Context, Result};
use jointfree_scene::Scenario;

/// A scenario from a file, or a built-in one by name (`default`, `dense`, `sharp`).
pub fn load_scenario(spec: Option<&Path>) -> Result<Scenario> {
    match spec {
        None => Ok(Scenario::default_scenario()),
        Some(p) => {
            if let Some(s) = p.to_str().and_then(Scenario::builtin) {
                if !p.exists() {
                    return Ok(s);
                }
            }
            Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))
        }
    }
}
