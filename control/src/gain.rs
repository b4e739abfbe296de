//! The control gain λ of eq. 13: constant, or adaptive in ‖s‖ (section 5.3).

use std::fmt;
use std::str::FromStr;

use crate::ControlError;

/// The gain λ > 0 of `τ = −λ L⁻¹ s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gain {
    /// The same λ at every error: exponential decay at rate λ.
    Constant(f64),
    /// `λ(‖s‖) = far + (at_zero − far) · exp(−rate ‖s‖)`: `at_zero` near the
    /// goal, where friction needs a stiff loop, `far` for large errors, where
    /// a high gain would saturate the legs and risk losing track.
    /// ‖s‖ mixes metres and radians, as in the paper.
    Adaptive { at_zero: f64, far: f64, rate: f64 },
}

impl Gain {
    /// The paper's adaptive gain, `0.8 + (8 − 0.8) e^(−200 ‖s‖)`.
    pub fn paper_adaptive() -> Self {
        Gain::Adaptive { at_zero: 8.0, far: 0.8, rate: 200.0 }
    }

    /// λ for an error of norm `s_norm`.
    pub fn lambda(&self, s_norm: f64) -> f64 {
        match *self {
            Gain::Constant(l) => l,
            Gain::Adaptive { at_zero, far, rate } => far + (at_zero - far) * (-rate * s_norm).exp(),
        }
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        let ok = |name: &'static str, v: f64, allow_zero: bool| {
            if v.is_finite() && (v > 0.0 || (allow_zero && v == 0.0)) {
                Ok(())
            } else {
                Err(ControlError::InvalidConfig { key: name, reason: format!("must be finite and > 0, got {v}") })
            }
        };
        match *self {
            Gain::Constant(l) => ok("gain", l, false),
            Gain::Adaptive { at_zero, far, rate } => {
                ok("gain.at_zero", at_zero, false)?;
                ok("gain.far", far, false)?;
                ok("gain.rate", rate, true)
            }
        }
    }
}

impl fmt::Display for Gain {
    /// `3`, `8`, `adaptive` (the paper's), or `adaptive(8,0.8,200)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Gain::Constant(l) => write!(f, "{l}"),
            g if g == Gain::paper_adaptive() => write!(f, "adaptive"),
            Gain::Adaptive { at_zero, far, rate } => write!(f, "adaptive({at_zero},{far},{rate})"),
        }
    }
}

impl FromStr for Gain {
    type Err = ControlError;

    /// A number (constant λ), `adaptive` (the paper's), or
    /// `adaptive(AT_ZERO,FAR,RATE)`.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let t = text.trim();
        let bad = |reason: String| ControlError::InvalidConfig { key: "gain", reason };
        let g = if t == "adaptive" {
            Gain::paper_adaptive()
        } else if let Some(inner) = t.strip_prefix("adaptive(").and_then(|r| r.strip_suffix(')')) {
            let v: Vec<f64> = inner
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| bad(format!("{text:?}: {e}")))?;
            if v.len() != 3 {
                return Err(bad(format!("{text:?}: expected adaptive(AT_ZERO,FAR,RATE)")));
            }
            Gain::Adaptive { at_zero: v[0], far: v[1], rate: v[2] }
        } else {
            Gain::Constant(t.parse::<f64>().map_err(|_| {
                bad(format!("{text:?} is neither a number, `adaptive` nor `adaptive(AT_ZERO,FAR,RATE)`"))
            })?)
        };
        g.validate()?;
        Ok(g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mutation: `exp(−‖s‖/rate)` for `exp(−rate ‖s‖)` fails λ(1) = 0.8.
    #[test]
    fn paper_gain_runs_from_8_to_0_8() {
        let g = Gain::paper_adaptive();
        assert_eq!(g.lambda(0.0), 8.0);
        assert!((g.lambda(1.0) - 0.8).abs() < 1e-80);
        // At ‖s‖ = 0.005 (5 mm): 0.8 + 7.2 e^-1.
        assert!((g.lambda(0.005) - (0.8 + 7.2 * (-1.0f64).exp())).abs() < 1e-12);
        let mut last = f64::INFINITY;
        for k in 0..100 {
            let l = g.lambda(k as f64 * 1e-3);
            assert!(l < last);
            last = l;
        }
    }

    #[test]
    fn parses_and_prints() {
        assert_eq!("3".parse::<Gain>().ok(), Some(Gain::Constant(3.0)));
        assert_eq!("adaptive".parse::<Gain>().ok(), Some(Gain::paper_adaptive()));
        let g: Gain = "adaptive(10, 1, 100)".parse().expect("valid");
        assert_eq!(g, Gain::Adaptive { at_zero: 10.0, far: 1.0, rate: 100.0 });
        assert_eq!(Gain::paper_adaptive().to_string(), "adaptive");
        assert_eq!(Gain::Constant(8.0).to_string(), "8");
        for bad in ["-1", "0", "fast", "adaptive(1,2)", "NaN"] {
            let e = bad.parse::<Gain>().expect_err(bad).to_string();
            assert!(e.contains("gain"), "{e}");
        }
    }
}
