//! The planar dot pattern carried by the mobile platform (eye-to-hand).

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::SceneError;

/// Dark dots on a light plate, or bright dots on a dark one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Polarity {
    Dark,
    Bright,
}

/// Which side of the pattern plane the camera sees the printed face from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Face {
    #[serde(rename = "+z")]
    PlusZ,
    #[serde(rename = "-z")]
    MinusZ,
}

impl Face {
    /// +1 for `+z`, −1 for `-z`.
    pub fn sign(self) -> f64 {
        match self {
            Face::PlusZ => 1.0,
            Face::MinusZ => -1.0,
        }
    }

    /// Whether a camera at `camera_from_pattern` sees this face: the
    /// camera's centre, in pattern coordinates, is on this side of the plane.
    /// The one face test of the renderer (truth, dot instances, occlusion)
    /// and the pose estimator (candidate poses).
    pub fn seen_from(self, camera_from_pattern: &Isometry3<f64>) -> bool {
        let camera_in_pattern = camera_from_pattern.inverse().translation.vector;
        camera_in_pattern.z * self.sign() > 0.0
    }
}

/// One dot: centre (x, y) in the pattern plane z = 0, radius r; metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dot {
    pub x: f64,
    pub y: f64,
    pub r: f64,
}

/// A coplanar dot pattern without rotational symmetry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pattern {
    pub polarity: Polarity,
    #[serde(default = "default_face")]
    pub viewed_from: Face,
    pub dots: Vec<Dot>,
}

fn default_face() -> Face {
    Face::PlusZ
}

impl Pattern {
    /// An `n` x `n` grid of dots of radius `r`, `spacing` apart, centred on
    /// the origin, with the dot at (−x, −y) corner enlarged to `marker_r` so
    /// that the pattern has no rotational symmetry. Dots listed row by row.
    pub fn grid(n: usize, spacing: f64, r: f64, marker_r: f64, polarity: Polarity) -> Self {
        Self::rect_grid(n, n, spacing, r, marker_r, polarity)
    }

    /// [`Pattern::grid`] with `cols` dots along x and `rows` along y.
    pub fn rect_grid(cols: usize, rows: usize, spacing: f64, r: f64, marker_r: f64, polarity: Polarity) -> Self {
        let (half_x, half_y) = ((cols as f64 - 1.0) / 2.0, (rows as f64 - 1.0) / 2.0);
        let mut dots = Vec::with_capacity(cols * rows);
        for row in 0..rows {
            for col in 0..cols {
                let is_marker = row == 0 && col == 0;
                dots.push(Dot {
                    x: (col as f64 - half_x) * spacing,
                    y: (row as f64 - half_y) * spacing,
                    r: if is_marker { marker_r } else { r },
                });
            }
        }
        Self { polarity, viewed_from: Face::PlusZ, dots }
    }

    /// Checks radii, finiteness, overlaps and that the pattern has enough
    /// dots; the error names the key ([`SceneError::InvalidValue`]).
    pub fn validate(&self) -> Result<(), SceneError> {
        if self.dots.len() < 4 {
            return Err(SceneError::value("dots", format!("a pose needs at least 4 dots, the pattern has {}", self.dots.len())));
        }
        for (i, d) in self.dots.iter().enumerate() {
            if !(d.x.is_finite() && d.y.is_finite()) {
                return Err(SceneError::value(format!("dots[{i}]"), "centre must be finite"));
            }
            if !(d.r.is_finite() && d.r > 0.0) {
                return Err(SceneError::value(format!("dots[{i}].r"), format!("radius must be > 0, got {}", d.r)));
            }
        }
        for i in 0..self.dots.len() {
            for j in i + 1..self.dots.len() {
                let (a, b) = (self.dots[i], self.dots[j]);
                if (a.x - b.x).hypot(a.y - b.y) <= a.r + b.r {
                    return Err(SceneError::value(format!("dots[{j}]"), format!("overlaps dots[{i}]")));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_has_one_marker_and_is_centred() {
        let p = Pattern::grid(3, 0.06, 0.008, 0.012, Polarity::Dark);
        assert_eq!(p.dots.len(), 9);
        assert_eq!(p.dots.iter().filter(|d| d.r == 0.012).count(), 1);
        let cx: f64 = p.dots.iter().map(|d| d.x).sum();
        let cy: f64 = p.dots.iter().map(|d| d.y).sum();
        assert!(cx.abs() < 1e-15 && cy.abs() < 1e-15);
        assert!(p.validate().is_ok());
    }

    #[test]
    fn overlapping_dots_are_rejected() {
        let mut p = Pattern::grid(3, 0.06, 0.008, 0.012, Polarity::Dark);
        p.dots[1].x = p.dots[0].x + 0.01;
        assert!(matches!(p.validate().expect_err("must be refused"), SceneError::InvalidValue { key, .. } if key == "dots[1]"));
    }

    #[test]
    fn the_face_seen_is_the_side_the_camera_centre_is_on() {
        use nalgebra::Vector3;
        // Pattern z towards the camera (rotated by pi about x): +z is seen.
        let flip = Isometry3::new(Vector3::new(0.0, 0.0, 1.0), Vector3::new(std::f64::consts::PI, 0.0, 0.0));
        assert!(Face::PlusZ.seen_from(&flip) && !Face::MinusZ.seen_from(&flip));
        let back = Isometry3::new(Vector3::new(0.0, 0.0, 1.0), Vector3::zeros());
        assert!(!Face::PlusZ.seen_from(&back) && Face::MinusZ.seen_from(&back));
        // Edge-on (camera in the plane) and NaN: neither face.
        let edge = Isometry3::translation(0.3, 0.2, 0.0);
        assert!(!Face::PlusZ.seen_from(&edge) && !Face::MinusZ.seen_from(&edge));
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert!(!Face::PlusZ.seen_from(&nan) && !Face::MinusZ.seen_from(&nan));
    }
}
