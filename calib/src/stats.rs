//! The χ² tail probability the monitor's tests need.

/// P(χ²_k > x): the regularized upper incomplete gamma function Q(k/2, x/2).
/// Series below a + 1, Lentz's continued fraction above (accurate in the
/// far tail, where alarms are decided).
pub fn chi2_sf(x: f64, k: f64) -> f64 {
    if x.is_nan() || k.is_nan() || k <= 0.0 {
        return f64::NAN;
    }
    if x <= 0.0 {
        return 1.0;
    }
    if x.is_infinite() {
        return 0.0;
    }
    let a = 0.5 * k;
    let x = 0.5 * x;
    let log_prefactor = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        let (mut term, mut sum, mut n) = (1.0 / a, 1.0 / a, a);
        for _ in 0..1000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (1.0 - sum * log_prefactor.exp()).max(0.0)
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (log_prefactor.exp() * h).clamp(0.0, 1.0)
    }
}

/// ln Γ(a), Lanczos (g = 7, 9 terms), for a > 0.
fn ln_gamma(a: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if a < 0.5 {
        // Reflection.
        let pi = std::f64::consts::PI;
        return (pi / (pi * a).sin()).ln() - ln_gamma(1.0 - a);
    }
    let a = a - 1.0;
    let mut s = G[0];
    for (i, g) in G.iter().enumerate().skip(1) {
        s += g / (a + i as f64);
    }
    let t = a + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (a + 0.5) * t.ln() - t + s.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against closed forms: k = 2 gives e^(−x/2); k = 1 gives erfc(√(x/2)),
    /// here through its known values; k = 4: e^(−x/2)(1 + x/2).
    /// Mutation: the continued fraction's `b += 2.0` as `b += 1.0`: fails.
    #[test]
    fn chi2_tail_matches_closed_forms() {
        for x in [0.1, 1.0, 3.0, 10.0, 40.0, 100.0] {
            let e2 = (-x / 2.0f64).exp();
            assert!((chi2_sf(x, 2.0) / e2 - 1.0).abs() < 1e-10, "k=2 x={x}");
            let e4 = e2 * (1.0 + x / 2.0);
            assert!((chi2_sf(x, 4.0) / e4 - 1.0).abs() < 1e-10, "k=4 x={x}");
        }
        // erfc(√(x/2)): x = 1 and x = 25 (a 5σ deviation).
        assert!((chi2_sf(1.0, 1.0) - 0.317_310_507_862_914_15).abs() < 1e-12);
        assert!((chi2_sf(25.0, 1.0) / 5.733_031_437_583_878e-7 - 1.0).abs() < 1e-9);
        // Far tails against Simpson's rule on the density (computed aside).
        for (x, k, p) in [(173.2, 100.0, 7.822_614_671_533e-6), (30.0, 3.0, 1.380_057_031_297e-6), (60.0, 10.0, 3.624_300_952_068e-9)] {
            assert!((chi2_sf(x, k) / p - 1.0).abs() < 1e-9, "x={x} k={k}: {:e}", chi2_sf(x, k));
        }
        assert_eq!(chi2_sf(0.0, 3.0), 1.0);
    }
}
