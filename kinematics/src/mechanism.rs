use nalgebra::{DMatrix, DVector, Isometry3};

/// A parallel kinematic machine with a closed-form inverse kinematic model,
/// written in the sensor frames (eq. 5 and 9). The paper's method needs only
/// this: the state is the pose, the joints follow from it.
pub trait ParallelMechanism {
    /// Number of actuated legs.
    fn leg_count(&self) -> usize;

    /// Joint values `q = IKM(fixed_from_mobile)` (eq. 5).
    fn inverse_kinematics(&self, fixed_from_mobile: &Isometry3<f64>) -> DVector<f64>;

    /// `D_inv` (legs x 6): maps the mobile-frame body twist `(v, ω)` to the
    /// joint velocities (eq. 9).
    fn differential_inverse(&self, fixed_from_mobile: &Isometry3<f64>) -> DMatrix<f64>;
}
