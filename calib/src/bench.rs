//! Solve-time figures for `jointfree bench`, each beside a baseline timed in
//! the same run: the same solver with finite-difference Jacobians, and the
//! paper's literal eq. 30 over all pairs.

use std::time::Instant;

use jointfree_scene::Scenario;

use crate::baseline::{calibrate_finite_differences, eq30_pairs_all};
use crate::synth::{limit_observations, PnpNoise, SynthSpec};
use crate::{calibrate, CalibError, CalibParams, Observation};

/// Median solve times, milliseconds.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchFigures {
    /// 64 poses x 6 legs, joint-free, per-leg fits (no covariances).
    pub calib_solve_ms: f64,
    /// The same with pose covariances: per-leg fits + the coupled GLS.
    pub calib_solve_coupled_ms: f64,
    /// 1000 poses x 6 legs, joint-free, per-leg fits.
    pub calib_solve_1000_ms: f64,
    /// Baseline: 64 poses, per-leg fits with finite-difference Jacobians.
    pub baseline_fd_ms: f64,
    /// Baseline: 64 poses, literal eq. 30 over the 992 pairs per leg.
    pub baseline_eq30_pairs_ms: f64,
}

impl BenchFigures {
    /// (key, value) pairs with units in the keys, for `--json`.
    pub fn entries(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("calib_solve_ms", self.calib_solve_ms),
            ("calib_solve_coupled_ms", self.calib_solve_coupled_ms),
            ("calib_solve_1000_ms", self.calib_solve_1000_ms),
            ("baseline_calib_fd_ms", self.baseline_fd_ms),
            ("baseline_calib_eq30_pairs_ms", self.baseline_eq30_pairs_ms),
        ]
    }
}

fn median_ms(runs: usize, mut f: impl FnMut() -> Result<(), CalibError>) -> Result<f64, CalibError> {
    let mut t = Vec::with_capacity(runs);
    for _ in 0..runs.max(1) {
        let t0 = Instant::now();
        f()?;
        t.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

/// Data of the benchmark: the default scenario's joint-limit poses with
/// 10 µm stops and 0.004 px PnP noise, `repeats` visits of the 64.
pub fn bench_data(repeats: usize) -> Vec<Observation> {
    let s = Scenario::default_scenario();
    let spec = SynthSpec {
        pnp: Some(PnpNoise { camera: s.camera_model(), pattern: s.pattern(), pixel_sigma: 0.004 }),
        repeats,
        seed: 9,
        ..SynthSpec::default()
    };
    // The default scenario's limit poses are reachable (tested in scene).
    limit_observations(&s.true_model(), &s.true_limits(), &s.home_pose(), &spec).map(|d| d.observations).unwrap_or_default()
}

/// Times the solvers, `runs` times each (median).
pub fn run(runs: usize) -> Result<BenchFigures, CalibError> {
    let with_cov = bench_data(1);
    let plain: Vec<Observation> = with_cov.iter().map(|o| Observation { covariance: None, ..o.clone() }).collect();
    let mut big: Vec<Observation> = bench_data(16).into_iter().map(|o| Observation { covariance: None, ..o }).collect();
    big.truncate(1000);
    let p = CalibParams::default();
    Ok(BenchFigures {
        calib_solve_ms: median_ms(runs, || calibrate(&plain, &p).map(|_| ()))?,
        calib_solve_coupled_ms: median_ms(runs, || calibrate(&with_cov, &p).map(|_| ()))?,
        calib_solve_1000_ms: median_ms(runs, || calibrate(&big, &p).map(|_| ()))?,
        baseline_fd_ms: median_ms(runs, || calibrate_finite_differences(&plain, &p).map(|_| ()))?,
        baseline_eq30_pairs_ms: median_ms(runs, || eq30_pairs_all(&plain, p.tolerance).map(|_| ()))?,
    })
}

#[cfg(test)]
mod tests {
    // The benchmark itself, in release a few seconds: not in a plain
    // `cargo test` (run it with `cargo test -p jointfree-calib --features
    // bench -- --ignored`).
    /// Mutation: `bench_data` reaching from the home pose in the CAD frames
    /// (`s.robot.home.isometry()` for `s.home_pose()`) times no data (the empty
    /// default): `run` refuses, too few observations, fails.
    #[test]
    #[ignore = "runs the benchmark"]
    fn figures_come_out_finite() {
        let f = super::run(1).expect("solves");
        for (k, v) in f.entries() {
            assert!(v.is_finite() && v > 0.0, "{k} = {v}");
        }
    }
}
