//! Solve time of the calibration, each beside its baseline in the same run.

use criterion::{criterion_group, criterion_main, Criterion};
use jointfree_calib::baseline::{calibrate_finite_differences, eq30_pairs_all};
use jointfree_calib::bench::bench_data;
use jointfree_calib::{calibrate, CalibParams, Observation};

fn solve(c: &mut Criterion) {
    let with_cov = bench_data(1);
    let plain: Vec<Observation> = with_cov.iter().map(|o| Observation { covariance: None, ..o.clone() }).collect();
    let mut big: Vec<Observation> = bench_data(16).into_iter().map(|o| Observation { covariance: None, ..o }).collect();
    big.truncate(1000);
    let p = CalibParams::default();
    let serial = CalibParams { parallel: false, ..p.clone() };
    let mut g = c.benchmark_group("solve_64x6");
    g.bench_function("joint_free_analytic", |b| b.iter(|| calibrate(&plain, &p).expect("solves")));
    g.bench_function("joint_free_analytic_serial", |b| b.iter(|| calibrate(&plain, &serial).expect("solves")));
    g.bench_function("joint_free_coupled_gls", |b| b.iter(|| calibrate(&with_cov, &p).expect("solves")));
    g.bench_function("baseline_finite_differences", |b| b.iter(|| calibrate_finite_differences(&plain, &p).expect("solves")));
    g.bench_function("baseline_eq30_all_pairs", |b| b.iter(|| eq30_pairs_all(&plain, p.tolerance).expect("solves")));
    g.finish();
    let mut g = c.benchmark_group("solve_1000x6");
    g.sample_size(20);
    g.bench_function("joint_free_analytic", |b| b.iter(|| calibrate(&big, &p).expect("solves")));
    g.bench_function("baseline_finite_differences", |b| b.iter(|| calibrate_finite_differences(&big, &p).expect("solves")));
    g.finish();
}

criterion_group!(benches, solve);
criterion_main!(benches);
