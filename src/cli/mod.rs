//! One module per subcommand, each with its `Args` and `run`.

pub mod bench;
pub mod calibrate;
pub mod calibrate_delta;
pub mod camera;
pub mod dataset;
pub mod demo;
pub mod detect;
pub mod differential;
pub mod joint;
pub mod limits;
pub mod monitor;
pub mod render;
pub mod replay;
pub mod report;
pub mod rig_sim;
pub mod scenario;
pub mod servo;
pub mod servo_delta;

use std::path::Path;

use anyhow::{bail, Context, Result};
use jointfree_scene::dataset::Dataset;
use jointfree_scene::{AnyScenario, GrayImage, Scenario};

/// A scenario of either mechanism from a file, or a built-in one by name
/// (`default`, `dense`, `sharp`, `delta`); a file of that name wins.
pub fn load_any_scenario(spec: Option<&Path>) -> Result<AnyScenario> {
    match spec {
        None => Ok(AnyScenario::GoughStewart(Scenario::default_scenario())),
        Some(p) => {
            if let Some(s) = p.to_str().and_then(AnyScenario::builtin) {
                if !p.exists() {
                    return Ok(s);
                }
            }
            AnyScenario::load(p).with_context(|| format!("loading scenario {}", p.display()))
        }
    }
}

/// A Gough-Stewart scenario (for the commands that have no Delta path),
/// or a refusal that says so.
pub fn load_scenario(spec: Option<&Path>) -> Result<Scenario> {
    match load_any_scenario(spec)? {
        AnyScenario::GoughStewart(s) => Ok(s),
        AnyScenario::Delta(s) => bail!(
            "scenario {:?} is a Delta robot's: this command drives Gough-Stewart platforms only (the Delta's are `dataset`, `calibrate` and `servo`)",
            s.name
        ),
    }
}

/// dataset.toml with at least one image, or a refusal that names what is
/// missing (before the reader's generic I/O error would).
pub fn load_dataset(dir: &Path) -> Result<Dataset> {
    load_dataset_of::<{ jointfree_kinematics::LEGS }>(dir)
}

/// [`load_dataset`] for a mechanism of `N` joints (a Delta's: 3).
pub fn load_dataset_of<const N: usize>(dir: &Path) -> Result<Dataset<N>> {
    if !dir.exists() {
        bail!("{}: no such folder or file (expected a data-set folder holding dataset.toml, or its dataset.toml)", dir.display());
    }
    if dir.is_dir() && !dir.join("dataset.toml").exists() {
        let empty = std::fs::read_dir(dir).map(|mut d| d.next().is_none()).unwrap_or(false);
        bail!(
            "{}: {}; a data-set folder holds dataset.toml and images/ (see `jointfree dataset --out DIR`)",
            dir.display(),
            if empty { "the folder is empty" } else { "no dataset.toml in this folder" }
        );
    }
    let ds = Dataset::<N>::read(dir).with_context(|| format!("loading data set {}", dir.display()))?;
    if ds.images.is_empty() {
        bail!("{}: the data set lists no images (no [[image]] in dataset.toml)", dir.display());
    }
    Ok(ds)
}

/// An image from disk, or why not, in words that name the file.
pub fn load_image(path: &Path) -> Result<GrayImage, String> {
    if !path.exists() {
        return Err(format!("image file not found: {}", path.display()));
    }
    GrayImage::load_png(path).map_err(|e| match e {
        jointfree_scene::SceneError::Io { path, source } => format!("cannot read image {}: {source}", path.display()),
        other => format!("cannot load image: {other}"),
    })
}
