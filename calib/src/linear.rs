//! The closed-form start: `‖R_j B + t_j − A‖² = L²` expands to
//!
//! `|t_j|² − L_part = 2 t_jᵀA − 2 (R_jᵀt_j)ᵀB + 2 ⟨R_j, A Bᵀ⟩ + c`
//!
//! which is linear in A, B, the nine entries of M = A Bᵀ and one constant
//! per limit (joint-free: `c_s = L_s² − |A|² − |B|²`), or in the offset and
//! one constant (joint readings: `(q + q0)² = q² + 2 q q0 + q0²`). The
//! linear least squares ignores that M must equal A Bᵀ, which is why it is
//! only a start. It is solved in a frame centred on the mean pose, where the
//! columns are well scaled, by an SVD that drops the directions the data do
//! not determine (M's symmetric part is seen only through second-order
//! rotation terms).

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::problem::Row;
use crate::Method;

/// A_i, B_i and the extra parameters (limit lengths, or the offset).
pub(crate) struct LinearStart {
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
    pub extras: Vec<f64>,
}

/// Chordal mean of the rotations, and the mean translation.
fn mean_pose(rows: &[Row]) -> (Matrix3<f64>, Vector3<f64>) {
    let mut sum = Matrix3::zeros();
    let mut t = Vector3::zeros();
    for r in rows {
        sum += r.r;
        t += r.t;
    }
    let rot = Rotation3::from_matrix_eps(&sum, 1e-12, 100, Rotation3::identity());
    let q = UnitQuaternion::from_rotation_matrix(&rot);
    (*q.to_rotation_matrix().matrix(), t / rows.len() as f64)
}

pub(crate) fn closed_form(rows: &[Row], method: Method, sides: usize) -> Result<LinearStart, String> {
    let (r0, t0) = mean_pose(rows);
    // Centred frame f' = R0ᵀ (f − t0): R' = R0ᵀ R, t' = R0ᵀ (t − t0), A' = R0ᵀ (A − t0).
    let n_extra = match method {
        Method::JointFree => sides,
        Method::Joints => 2,
        Method::InverseModel => 1,
    };
    let cols = 15 + n_extra;
    let m = rows.len();
    if m < cols {
        return Err(format!("{m} equations for {cols} linear unknowns"));
    }
    let mut design = DMatrix::zeros(m, cols);
    let mut rhs = DVector::zeros(m);
    for (j, row) in rows.iter().enumerate() {
        let r = r0.transpose() * row.r;
        let t = r0.transpose() * (row.t - t0);
        let rt = r.transpose() * t;
        for k in 0..3 {
            design[(j, k)] = 2.0 * t[k];
            design[(j, 3 + k)] = -2.0 * rt[k];
        }
        for k in 0..3 {
            for l in 0..3 {
                design[(j, 6 + 3 * k + l)] = 2.0 * r[(k, l)];
            }
        }
        let mut y = t.norm_squared();
        match method {
            Method::JointFree => design[(j, 15 + row.side)] = 1.0,
            Method::Joints => {
                design[(j, 15)] = 2.0 * row.q;
                design[(j, 16)] = 1.0;
                y -= row.q * row.q;
            }
            Method::InverseModel => {
                design[(j, 15)] = 1.0;
                y -= row.q * row.q;
            }
        }
        rhs[j] = y;
    }
    // Unit column norms, then an SVD with a relative cut-off.
    let scale: Vec<f64> = (0..cols).map(|c| design.column(c).norm().max(1e-300)).collect();
    for (c, s) in scale.iter().enumerate() {
        design.column_mut(c).scale_mut(1.0 / s);
    }
    let svd = design.svd(true, true);
    let smax = svd.singular_values.max();
    let z = svd.solve(&rhs, 1e-9 * smax).map_err(|e| e.to_string())?;
    let x: Vec<f64> = (0..cols).map(|c| z[c] / scale[c]).collect();
    let a_c = Vector3::new(x[0], x[1], x[2]);
    let b = Vector3::new(x[3], x[4], x[5]);
    let a = r0 * a_c + t0;
    // Extras from the constraint itself at this A, B (more robust than
    // inverting the constants, which absorb M's inconsistency).
    let lengths: Vec<f64> = rows.iter().map(|row| row.leg_vector(&a, &b).norm()).collect();
    let extras = method.extras_from_lengths(rows, &lengths, sides);
    if !(a.iter().chain(b.iter()).chain(extras.iter()).all(|v| v.is_finite())) {
        return Err("non-finite solution".into());
    }
    Ok(LinearStart { a, b, extras })
}
